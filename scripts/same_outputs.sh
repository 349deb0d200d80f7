#!/usr/bin/env bash
# Runs a fixed subset of the demo jobs with two partpose binaries and checks that every
# estimate, track, grasp, report figure and resumed study is the same (timings and paths
# aside). For refactors that must not change results.
#
#   scripts/same_outputs.sh OLD_BIN NEW_BIN DATASET OUT
#
# DATASET: a demo dataset (`partpose synth --out DATASET`). Run from the repository root: the
# learned runs use ./trials. About 5 minutes per binary on 2 cores.
set -euo pipefail
OLD=$1; NEW=$2; D=$3; OUT=$4
run() {
  local bin=$1 o=$2
  mkdir -p "$o"
  "$bin" estimate --dataset "$D" --split test --stride 27 --jobs 2 --quiet --out "$o/learned/results.csv"
  "$bin" estimate --dataset "$D" --split test --stride 27 --jobs 2 --quiet --roi demo-rigid --out "$o/rigid/results.csv"
  "$bin" estimate --dataset "$D" --split test --stride 27 --jobs 2 --quiet --training-free --out "$o/tf/results.csv"
  "$bin" estimate --dataset "$D" --split test --stride 27 --jobs 2 --quiet --obj-id 3 --roi 0.5,0.4,0.6,0.3 --out "$o/num/results.csv"
  "$bin" track --dataset "$D" --split test --scene 1 --obj-id 1 --quiet --out "$o/track/results.csv"
  "$bin" grasp --dataset "$D" --results "$o/learned/results.csv" --quiet --out "$o/grasps.json"
  "$bin" eval --dataset "$D" --split test --results "$o/learned/results.csv" "$o/tf/results.csv" --names learned,tf --out "$o/report" > /dev/null
  rm -rf "$o/study1" && mkdir -p "$o/study1" && cp trials/obj_000001/journal.jsonl "$o/study1/"
  "$bin" train --dataset "$D" --obj-id 1 --study "$o/study1" --trials 200 --quiet
}
run "$OLD" "$OUT/old"
run "$NEW" "$OUT/new"
python3 - "$OUT" <<'PY'
import json, re, sys
out = sys.argv[1]
def norm(o, root):
    if isinstance(o, dict):
        return {k: norm(v, root) for k, v in o.items()
                if not re.search('time|_ms|seconds|command|study$|estimate_config', k)}
    if isinstance(o, list):
        return [norm(v, root) for v in o]
    if isinstance(o, str):
        return o.replace(root, 'OUT')
    return o
def csv(p):
    return [l.rsplit(',', 1)[0] for l in open(p)]
def jsonl(p, root):
    return [norm(json.loads(l), root) for l in open(p)]
same = True
for m in ['learned', 'rigid', 'tf', 'num', 'track']:
    a, b = f'{out}/old/{m}/results', f'{out}/new/{m}/results'
    for what, x, y in [('csv', csv(a + '.csv'), csv(b + '.csv')),
                       ('jsonl', jsonl(a + '.jsonl', f'{out}/old'), jsonl(b + '.jsonl', f'{out}/new'))]:
        ok = x == y
        same &= ok
        print(f'{m:8} {what:6} {len(x):4} rows {"same" if ok else "DIFFER"}')
for f in ['grasps.json', 'report/summary.json', 'study1/roi.json']:
    x = norm(json.load(open(f'{out}/old/{f}')), f'{out}/old')
    y = norm(json.load(open(f'{out}/new/{f}')), f'{out}/new')
    if f.endswith('roi.json'):
        x = {k: x.get(k) for k in ['roi', 'mask_weights', 'best_trial', 'objective', 'trials']}
        y = {k: y.get(k) for k in ['roi', 'mask_weights', 'best_trial', 'objective', 'trials']}
    ok = x == y
    same &= ok
    print(f'{f:22} {"same" if ok else "DIFFER"}')
sys.exit(0 if same else 1)
PY
