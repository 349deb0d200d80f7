#!/usr/bin/env python3
"""Our TPE (`partpose bench tpe`) against Optuna's TPESampler(multivariate=True).

Same functions, same unit-cube parametrisation (each coordinate suggested in [0, 1] and
mapped onto the function's domain), same seeds 0..N-1 and trial budget. Reports, per function
and dimension, the regret (best value − global minimum) after 50/100/200 trials: mean and
median for both, a two-sided Mann–Whitney U test (normal approximation with tie correction;
the runs are independent, the seeds do not pair them) and a sign test over seeds; and the
time per suggestion near the end (mean of the last 10 suggestions of each run) in wall-clock
and in thread CPU time, with the speed ratio.

Usage: python3 benches/tpe_vs_optuna.py [--seeds 20] [--trials 200] [--dims 2 4 6]
       [--functions sphere rosenbrock styblinski] [--binary target/release/partpose] [--json OUT]
"""
import argparse
import json
import math
import subprocess
import sys
import time

import optuna

BOUNDS = {"sphere": (-5.12, 5.12), "rosenbrock": (-2.048, 2.048), "styblinski": (-5.0, 5.0)}
TIMED = 10


def minimum(function, dim):
    return -39.16616570377142 * dim if function == "styblinski" else 0.0


def evaluate(function, u):
    lo, hi = BOUNDS[function]
    x = [lo + (hi - lo) * v for v in u]
    if function == "sphere":
        return sum(v * v for v in x)
    if function == "rosenbrock":
        return sum(100.0 * (x[i + 1] - x[i] ** 2) ** 2 + (1.0 - x[i]) ** 2 for i in range(len(x) - 1))
    return sum(0.5 * (v**4 - 16.0 * v * v + 5.0 * v) for v in x)


def run_optuna(function, dim, seed, trials, checkpoints):
    sampler = optuna.samplers.TPESampler(multivariate=True, seed=seed)
    study = optuna.create_study(sampler=sampler)
    best, bests = math.inf, []
    wall = cpu = 0.0
    for n in range(trials):
        timed = n >= trials - TIMED
        t0, c0 = time.perf_counter(), time.thread_time()
        trial = study.ask()
        u = [trial.suggest_float(f"x{i}", 0.0, 1.0) for i in range(dim)]
        if timed:
            wall += time.perf_counter() - t0
            cpu += time.thread_time() - c0
        value = evaluate(function, u)
        study.tell(trial, value)
        best = min(best, value)
        bests.append(best)
    regrets = [bests[c - 1] - minimum(function, dim) for c in checkpoints]
    k = min(TIMED, trials)
    return regrets, wall / k * 1e6, cpu / k * 1e6


def run_ours(binary, function, dim, seeds, trials):
    out = subprocess.run(
        [binary, "bench", "tpe", "--function", function, "--dim", str(dim), "--seeds", str(seeds),
         "--trials", str(trials), "--json"],
        check=True, capture_output=True, text=True,
    ).stdout
    return json.loads(out)


def median(v):
    s = sorted(v)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


def normal_sf(z):
    return 0.5 * math.erfc(z / math.sqrt(2.0))


def mann_whitney(a, b):
    """Two-sided p-value and the probability P(a < b) + ½P(a = b) (the 'common language'
    effect size: > 0.5 means a tends to be smaller, i.e. better)."""
    pooled = sorted([(v, 0) for v in a] + [(v, 1) for v in b])
    ranks = [0.0] * len(pooled)
    i, ties = 0, 0.0
    while i < len(pooled):
        j = i
        while j + 1 < len(pooled) and pooled[j + 1][0] == pooled[i][0]:
            j += 1
        for k in range(i, j + 1):
            ranks[k] = 0.5 * (i + j) + 1.0
        t = j - i + 1
        ties += t**3 - t
        i = j + 1
    n1, n2 = len(a), len(b)
    r1 = sum(r for r, (_, g) in zip(ranks, pooled) if g == 0)
    u1 = r1 - n1 * (n1 + 1) / 2.0
    n = n1 + n2
    sigma = math.sqrt(n1 * n2 / 12.0 * ((n + 1) - ties / (n * (n - 1))))
    z = 0.0 if sigma == 0 else (u1 - n1 * n2 / 2.0) / sigma
    p = min(1.0, 2.0 * normal_sf(abs(z)))
    # u1 counts pairs with a > b; the share with a < b is the effect size.
    return p, 1.0 - u1 / (n1 * n2)


def sign_test(a, b):
    """Seeds where ours is better / worse, and the two-sided binomial p-value."""
    wins = sum(x < y for x, y in zip(a, b))
    losses = sum(x > y for x, y in zip(a, b))
    n = wins + losses
    if n == 0:
        return wins, losses, 1.0
    k = min(wins, losses)
    p = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return wins, losses, min(1.0, 2.0 * p)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--dims", type=int, nargs="+", default=[2, 4, 6])
    ap.add_argument("--functions", nargs="+", default=["sphere", "rosenbrock", "styblinski"])
    ap.add_argument("--binary", default="target/release/partpose")
    ap.add_argument("--json", help="also write all numbers here")
    args = ap.parse_args()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    checkpoints = [c for c in (50, 100, 200) if c <= args.trials] or [args.trials]

    print(f"optuna {optuna.__version__}; {args.seeds} seeds x {args.trials} trials; regret = best - minimum; "
          f"MWU = two-sided Mann-Whitney p; P(ours<optuna) = effect size; sign = seeds ours better/worse (p)")
    header = (f"{'function':<11}{'D':>2}{'n':>5} | {'ours mean':>10}{'optuna mean':>12} | {'ours med':>10}"
              f"{'optuna med':>11} | {'MWU p':>6}{'P(<)':>6} | {'sign':>8}{'p':>7}")
    print(header)
    print("-" * len(header))
    results, speed_rows = [], []
    for function in args.functions:
        for dim in args.dims:
            ours = run_ours(args.binary, function, dim, args.seeds, args.trials)
            opt = [run_optuna(function, dim, s, args.trials, checkpoints) for s in range(args.seeds)]
            for ci, c in enumerate(checkpoints):
                a = ours["best_regret"][ours["checkpoints"].index(c)]
                b = [r[0][ci] for r in opt]
                p, effect = mann_whitney(a, b)
                w, l, sp = sign_test(a, b)
                row = dict(function=function, dim=dim, trials=c, ours_mean=sum(a) / len(a),
                           optuna_mean=sum(b) / len(b), ours_median=median(a), optuna_median=median(b),
                           mwu_p=p, p_ours_better=effect, sign_wins=w, sign_losses=l, sign_p=sp)
                results.append(row)
                print(f"{function:<11}{dim:>2}{c:>5} | {row['ours_mean']:>10.4g}{row['optuna_mean']:>12.4g} | "
                      f"{row['ours_median']:>10.4g}{row['optuna_median']:>11.4g} | {p:>6.2f}{effect:>6.2f} | "
                      f"{w:>3}/{l:<3}{sp:>8.2f}")
            o_wall = sum(r[1] for r in opt) / len(opt)
            o_cpu = sum(r[2] for r in opt) / len(opt)
            speed_rows.append(dict(function=function, dim=dim, ours_us=ours["us_per_suggestion"],
                                   ours_cpu_us=ours.get("cpu_us_per_suggestion"), optuna_us=o_wall,
                                   optuna_cpu_us=o_cpu))
            sys.stdout.flush()
    print()
    print(f"time per suggestion at {args.trials} trials (mean of the last {TIMED} of each run)")
    print(f"{'function':<11}{'D':>2} | {'ours µs':>9}{'optuna µs':>11}{'ratio':>8} | {'ours CPU':>9}{'optuna CPU':>11}{'ratio':>8}")
    for r in speed_rows:
        cpu = r["ours_cpu_us"]
        cpu_ratio = (r["optuna_cpu_us"] / cpu) if cpu else float("nan")
        print(f"{r['function']:<11}{r['dim']:>2} | {r['ours_us']:>9.1f}{r['optuna_us']:>11.1f}"
              f"{r['optuna_us'] / r['ours_us']:>7.0f}x | {cpu if cpu else float('nan'):>9.1f}"
              f"{r['optuna_cpu_us']:>11.1f}{cpu_ratio:>7.0f}x")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"quality": results, "speed": speed_rows, "seeds": args.seeds, "trials": args.trials}, f,
                      indent=1)


if __name__ == "__main__":
    main()
