"""Agreement between labellers who labelled the same start state (same task, same
``Execution.start_digest``; ``order=agreement`` offers such states).

Per state each labeller counts with their first execution from it whose step 0 is committed; every
pair of labellers of a state is one comparison of that step: the same action (segment), and the same
outcome, the committed candidate's stored result: whether it tied the goal (``Step.result_is_knot``),
its loose knot type and its crossing count. Simulations are deterministic, so the same action has the
same outcome; different actions can reach the same outcome class. A step stored without its candidate
row (not labelled in the app) has no outcome: its comparisons count for the action only.
"""

from __future__ import annotations

import itertools
from collections import defaultdict
from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from db.models import Candidate, Execution, Labeler, Step
from server.labeling.errors import NotFound
from server.labeling.task_info import known_tasks


@dataclass(frozen=True)
class FirstChoice:
    action: str
    outcome: tuple[bool | None, str | None, int | None] | None  # ties the goal, loose knot type, crossings


@dataclass
class Tally:
    n: int = 0
    same_action: int = 0
    outcomes: int = 0  # comparisons where both outcomes are known
    same_outcome: int = 0

    def add(self, a: FirstChoice, b: FirstChoice) -> None:
        self.n += 1
        self.same_action += a.action == b.action
        if a.outcome is not None and b.outcome is not None:
            self.outcomes += 1
            self.same_outcome += a.outcome == b.outcome

    def public(self) -> dict[str, Any]:
        return {"n_same_action": self.same_action, "n_outcomes_compared": self.outcomes,
                "n_same_outcome": self.same_outcome,
                "same_action_rate": self.same_action / self.n if self.n else None,
                "same_outcome_rate": self.same_outcome / self.outcomes if self.outcomes else None}


def first_choices(session: Session, task: str | None) -> dict[tuple[str, str], dict[str, FirstChoice]]:
    """(task, start digest) -> labeller -> their first committed step 0 from that state."""
    query = (select(Execution.task, Execution.start_digest, Labeler.name, Step.action, Step.result_is_knot,
                    Candidate.knot_type, Candidate.n_crossings, Candidate.id)
             .join(Step, (Step.execution_id == Execution.id) & (Step.index == 0))
             .join(Labeler, Step.labeler_id == Labeler.id)
             .outerjoin(Candidate, (Candidate.step_id == Step.id) & (Candidate.segment_name == Step.action))
             .where(Execution.start_digest.is_not(None), Step.action.is_not(None))
             .order_by(Execution.id))
    if task is not None:
        query = query.where(Execution.task == task)
    states: dict[tuple[str, str], dict[str, FirstChoice]] = defaultdict(dict)
    for task_name, digest, name, action, knot, knot_type, crossings, candidate_id in session.execute(query):
        if digest is None or action is None:  # as the query asks; for the type checker
            continue
        outcome = (knot, knot_type, crossings) if candidate_id is not None else None
        states[(task_name, digest)].setdefault(name, FirstChoice(action, outcome))
    return states


def agreement_summary(session: Session, *, task: str | None = None) -> list[dict[str, Any]]:
    """Per task (those with a state labelled twice): the shared states and the pooled rates, and per
    labeller pair (names in order) the same."""
    if task is not None and task not in known_tasks():
        raise NotFound(f"unknown task {task!r}; known: {sorted(known_tasks())}")
    totals: dict[str, Tally] = defaultdict(Tally)
    shared: dict[str, int] = defaultdict(int)
    pairs: dict[str, dict[tuple[str, str], Tally]] = defaultdict(lambda: defaultdict(Tally))
    for (task_name, _), by_labeler in first_choices(session, task).items():
        if len(by_labeler) < 2:
            continue
        shared[task_name] += 1
        for a, b in itertools.combinations(sorted(by_labeler), 2):
            pairs[task_name][(a, b)].add(by_labeler[a], by_labeler[b])
            totals[task_name].add(by_labeler[a], by_labeler[b])
    return [{"task": name, "n_shared_states": shared[name], "n_comparisons": totals[name].n, **totals[name].public(),
             "pairs": [{"labeler_a": a, "labeler_b": b, "n_shared_states": tally.n, **tally.public()}
                       for (a, b), tally in sorted(pairs[name].items())]}
            for name in sorted(shared)]
