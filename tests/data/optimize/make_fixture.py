"""Writes optuna_written.jsonl (a study written by Python optuna) and its expected contents.

Run from this folder with optuna 5.1: python3 make_fixture.py. The fixture has COMPLETE,
PRUNED, FAIL and one RUNNING trial (asked, never told: what a crash leaves), user attributes
(one non-finite, which Python writes as a bare `Infinity` token), a study user attribute and
a second study in the same file.
"""
import json
import math
import os

import optuna
from optuna.storages import JournalStorage
from optuna.storages.journal import JournalFileBackend

PATH = "optuna_written.jsonl"
if os.path.exists(PATH):
    os.remove(PATH)
optuna.logging.set_verbosity(optuna.logging.WARNING)
storage = JournalStorage(JournalFileBackend(PATH))
other = optuna.create_study(study_name="other", storage=storage)
other.optimize(lambda t: t.suggest_float("z", -1, 1) ** 2, n_trials=3)
study = optuna.create_study(
    study_name="fixture", storage=storage, sampler=optuna.samplers.TPESampler(seed=3)
)
study.set_user_attr("object", 7)


def objective(trial):
    x = trial.suggest_float("mx", 0.0, 1.0)
    y = trial.suggest_float("my", 0.0, 1.0)
    trial.set_user_attr("pairs", 20)
    if trial.number == 4:
        raise RuntimeError("no estimate")
    if trial.number == 6:
        trial.report(float("nan"), 0)
        raise optuna.TrialPruned()
    if trial.number == 8:
        trial.set_user_attr("worst", float("inf"))
    return (x - 0.3) ** 2 + (y - 0.6) ** 2


study.optimize(objective, n_trials=12, catch=(RuntimeError,))


def token(v):
    """Non-finite floats as the bare tokens json.dumps writes (ours reads them as strings)."""
    if isinstance(v, float) and not math.isfinite(v):
        return "NaN" if v != v else ("Infinity" if v > 0 else "-Infinity")
    return v


running = study.ask()
running.suggest_float("mx", 0.0, 1.0)
expected = {
    "study_user_attrs": study.user_attrs,
    "trials": [
        {
            "number": t.number,
            "state": t.state.name,
            "value": t.value,
            "params": t.params,
            "user_attrs": {k: token(v) for k, v in t.user_attrs.items()},
        }
        for t in study.trials
    ],
}
with open("optuna_written.expected.json", "w") as f:
    json.dump(expected, f, indent=1, sort_keys=True)
