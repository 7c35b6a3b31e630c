"""scripts/diagnose_general.py: one traced run, and the greedy success of both policies at the end
(its counts are refused with the other scripts' in test_sweep.py)."""

import dataclasses
import re
import sys
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


@pytest.fixture
def diagnose(monkeypatch):
    monkeypatch.syspath_prepend(str(SCRIPTS))
    import diagnose_general

    return diagnose_general


def test_final_episodes_scores_the_acting_and_the_learning_policy(diagnose, monkeypatch, capsys) -> None:
    # A short GridHoming run (the task's 10 000 steps cut to 1000), 7 greedy episodes at the end.
    short = dataclasses.replace(diagnose.TASKS["GridHoming"], steps=1000)
    monkeypatch.setitem(diagnose.TASKS, "GridHoming", short)
    monkeypatch.setattr(sys, "argv", ["diagnose_general.py", "GridHoming", "--no-reflection", "--final-episodes", "7"])
    diagnose.main()
    out = capsys.readouterr().out
    assert len(re.findall(r"^\s*\d+ eps ", out, flags=re.M)) == 10  # the trace, every tenth of the steps
    rates = dict(re.findall(r"^(acting|learning) policy: greedy success ([0-9.]+) over 7 episodes$", out, flags=re.M))
    assert set(rates) == {"acting", "learning"}
    for rate in rates.values():  # a share of 7 episodes
        assert any(abs(float(rate) - k / 7) < 1e-3 for k in range(8))
