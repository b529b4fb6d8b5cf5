"""Every registered task passes the conformance check, and the check can fail."""

from __future__ import annotations

import dataclasses

import pytest

from core.benchmark import conformance
from core.benchmark.tasks import TASKS


# The figure-eight's check (about 40 s: its library replays are four times an overhand's) runs in the
# slow suite; the default suite keeps the overhand's.
@pytest.mark.parametrize("task", [pytest.param(t, marks=pytest.mark.slow) if t == "figure_eight" else t
                                  for t in sorted(TASKS)])
def test_every_registered_task_conforms(task: str) -> None:
    conformance.check_task(task)


def test_the_check_fails_on_a_task_whose_goal_is_not_what_its_library_ties(monkeypatch: pytest.MonkeyPatch) -> None:
    wrong = dataclasses.replace(TASKS["overhand"], goal="figure_eight")
    monkeypatch.setitem(conformance.TASKS, "overhand", wrong)
    with pytest.raises(AssertionError, match="replayed"):
        conformance.check_task("overhand")
