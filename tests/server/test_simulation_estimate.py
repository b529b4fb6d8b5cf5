"""The cold-start estimate the label page shows (issue 20): how long the queued and running candidates
of a step still take, from its finished candidates' times or the server's last simulations."""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import Any

import pytest

from db.base import utcnow
from db.models import Candidate, CandidateStatus
from server.labeling.views import progress_estimate, remaining_seconds
from tests.server.conftest import ClientFactory, labeling_settings


def test_remaining_seconds_schedules_the_queue_on_the_free_workers() -> None:
    assert remaining_seconds(10.0, [], 0, 2) == 0.0
    assert remaining_seconds(10.0, [], 1, 2) == 10.0
    assert remaining_seconds(10.0, [], 10, 2) == 50.0  # five rounds of two
    assert remaining_seconds(10.0, [4.0, 8.0], 2, 2) == pytest.approx(16.0)  # 2 s and 6 s left, then 10 each
    assert remaining_seconds(10.0, [15.0], 0, 1) == 0.0  # overdue: any moment now


def candidate(rank: int, status: CandidateStatus, **values: Any) -> Candidate:
    return Candidate(rank=rank, segment_name=f"s{rank}", registration_cost=float(rank), sim_status=status, **values)


def test_the_estimate_uses_the_steps_times_else_the_servers(make_client: ClientFactory, tiny_library: Path) -> None:
    client = make_client(**labeling_settings(tiny_library, sim_workers=2))
    ctx: Any = client.app.state  # type: ignore[attr-defined]
    labeling = ctx.labeling
    queued = [candidate(r, CandidateStatus.PENDING, requested_at=utcnow()) for r in range(2, 5)]
    running = candidate(1, CandidateStatus.RUNNING, updated_at=utcnow() - dt.timedelta(seconds=3))
    done = candidate(0, CandidateStatus.DONE, sim_seconds=12.0)
    step = [done, running, *queued]
    estimate = progress_estimate(step, labeling)
    assert estimate["workers"] == 2 and estimate["seconds_per_candidate"] == 12.0
    assert estimate["queued"] == 3 and estimate["running"] == 1
    # the running one has ~9 s left; the idle worker takes a queued one now (12), the next two follow
    assert estimate["remaining_seconds"] == pytest.approx(24.0, abs=0.5)

    nothing_done = progress_estimate([running, *queued], labeling)
    measured = labeling.simulator.seconds_per_candidate()  # a fresh database: nothing measured yet
    assert measured is None and nothing_done["seconds_per_candidate"] is None
    assert nothing_done["remaining_seconds"] is None
    assert progress_estimate([done], labeling)["remaining_seconds"] is None  # nothing left to wait for
