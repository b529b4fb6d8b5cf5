"""Labelling throughput per labeller, from the commit timestamps of their steps.

The time a label took is the gap since the labeller's previous commit (any execution, any task). A
gap over ``IDLE_GAP_SECONDS`` is a break, not labelling, and is left out, as is each session's first
commit (nothing to measure it from). Labels per hour = measured labels / their summed gaps.
"""

from __future__ import annotations

import statistics
from collections import defaultdict
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from db.models import Step

IDLE_GAP_SECONDS = 15 * 60.0  # longer than any one decision seen: a break or another task


@dataclass(frozen=True)
class Throughput:
    labels_per_hour: float | None
    median_seconds_per_label: float | None


NO_THROUGHPUT = Throughput(None, None)


def label_gaps(commit_times: list[float]) -> list[float]:
    """Seconds between consecutive commits (sorted), breaks left out."""
    times = sorted(commit_times)
    return [b - a for a, b in zip(times, times[1:], strict=False) if b - a <= IDLE_GAP_SECONDS]


def throughput_of(commit_times: list[float]) -> Throughput:
    gaps = label_gaps(commit_times)
    total = sum(gaps)
    if not gaps or total <= 0:
        return NO_THROUGHPUT
    return Throughput(3600.0 * len(gaps) / total, statistics.median(gaps))


def throughput(session: Session, labeler_ids: list[int]) -> dict[int, Throughput]:
    times: dict[int, list[float]] = defaultdict(list)
    rows = session.execute(select(Step.labeler_id, Step.committed_at)
                           .where(Step.labeler_id.in_(labeler_ids), Step.committed_at.is_not(None)))
    for labeler_id, committed_at in rows:
        if labeler_id is not None and committed_at is not None:  # as the query asks; for the type checker
            times[labeler_id].append(committed_at.timestamp())
    return {labeler_id: throughput_of(stamps) for labeler_id, stamps in times.items()}
