"""Records the bootstrap replications a benchmark module asks of its interval estimates (benchmarks/stats.py)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import stats


def record_bootstrap_reps(monkeypatch, module) -> list[int]:
    """
    :param monkeypatch: pytest's monkeypatch fixture
    :param module: a benchmark module that imported ``iqm_with_interval`` (and maybe ``mean_with_interval``)
    :return: the list that every later interval estimate of the module appends its ``reps`` to; a call that leaves
        ``reps`` out appends the default, :data:`stats.BOOTSTRAP_REPS`
    """
    asked: list[int] = []

    def recorded(estimate):
        def recording(scores, reps=stats.BOOTSTRAP_REPS, seed=0):
            asked.append(reps)
            return estimate(scores, reps, seed)

        return recording

    for name in ("iqm_with_interval", "mean_with_interval"):
        if hasattr(module, name):
            monkeypatch.setattr(module, name, recorded(getattr(stats, name)))
    return asked
