"""Migrations and models agree, and the migrations run both ways."""

from __future__ import annotations

import json
from pathlib import Path

from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect, select, text

from db.migrate import current_revision, downgrade, head_revision, upgrade_to_head
from db.models import Base, Candidate, Execution, Labeler, ReviewVerdict, Step, StepReview, start_digest
from db.session import create_db_engine, create_session_factory
from tests.db.sample_data import populate


def _diffs(url: str) -> list:
    engine = create_db_engine(url)
    try:
        with engine.connect() as connection:
            context = MigrationContext.configure(connection, opts={"compare_type": True})
            return compare_metadata(context, Base.metadata)
    finally:
        engine.dispose()


def _tables(url: str) -> set[str]:
    engine = create_db_engine(url)
    try:
        return set(inspect(engine).get_table_names())
    finally:
        engine.dispose()


def _populated_at_head(tmp_path: Path) -> str:
    """A database at the head revision holding ``populate``'s rows; its URL."""
    url = f"sqlite:///{tmp_path / 'm.db'}"
    upgrade_to_head(url)
    engine = create_db_engine(url)
    try:
        with create_session_factory(engine)() as session:
            populate(session)
            session.commit()
    finally:
        engine.dispose()
    return url


def test_upgraded_database_matches_models(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'm.db'}"
    assert current_revision(url) is None
    assert upgrade_to_head(url) == head_revision()
    assert _diffs(url) == []
    assert _tables(url) == set(Base.metadata.tables) | {"alembic_version"}


def test_upgrade_downgrade_upgrade(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'm.db'}"
    upgrade_to_head(url)
    upgrade_to_head(url)  # idempotent
    downgrade(url, "base")
    assert current_revision(url) is None
    assert _tables(url) == {"alembic_version"}
    upgrade_to_head(url)
    assert current_revision(url) == head_revision()
    assert _diffs(url) == []


def test_0004_adds_the_pull_verdict_and_keeps_the_candidates(tmp_path: Path) -> None:
    """Candidates simulated before the pull test survive the migration, with no verdict (NULL)."""
    url = _populated_at_head(tmp_path)

    def candidates() -> list[tuple]:
        return _rows(url, "SELECT id, step_id, segment_name, sim_status, knot_type, failure_cause FROM candidates "
                          "ORDER BY id")

    def columns() -> set[str]:
        return _columns(url, "candidates")

    before = candidates()
    assert len(before) > 10
    downgrade(url, "0003")
    assert current_revision(url) == "0003"
    assert not {"pull_verdict", "pull_replay_from"} & columns()
    assert candidates() == before
    upgrade_to_head(url)
    assert {"pull_verdict", "pull_replay_from"} <= columns()
    assert candidates() == before
    engine = create_db_engine(url)
    try:
        with create_session_factory(engine)() as session:
            rows = list(session.scalars(select(Candidate)))
            assert rows and all(c.pull_verdict is None and c.pull_replay_from is None for c in rows)
            # an old row keeps its data and gets a verdict like a new one
            rows[0].pull_verdict = {"goal": "overhand", "passed": True}
            session.commit()
        with engine.connect() as connection:
            stored = connection.execute(text("SELECT pull_verdict FROM candidates WHERE id = :i"),
                                        {"i": rows[0].id}).scalar_one()
            assert json.loads(stored) == {"goal": "overhand", "passed": True}
            assert connection.execute(text("SELECT count(*) FROM candidates WHERE pull_verdict IS NULL")).scalar_one() \
                == len(before) - 1
    finally:
        engine.dispose()


def _rows(url: str, query: str) -> list[tuple]:
    engine = create_db_engine(url)
    try:
        with engine.connect() as connection:
            return list(connection.execute(text(query)).all())
    finally:
        engine.dispose()


def test_0005_adds_the_unsure_mark_and_rebuilding_steps_keeps_what_refers_to_them(tmp_path: Path) -> None:
    """The steps table is rebuilt both ways (SQLite batch mode): its candidates (ON DELETE CASCADE)
    and its failure states' step ids (SET NULL) must survive that."""
    url = _populated_at_head(tmp_path)
    steps = "SELECT id, execution_id, \"index\", action FROM steps ORDER BY id"
    candidates = "SELECT id, step_id, segment_name FROM candidates ORDER BY id"
    failures = "SELECT id, step_id FROM failure_states ORDER BY id"
    before = [_rows(url, q) for q in (steps, candidates, failures)]
    assert len(before[1]) > 10 and any(step_id is not None for _, step_id in before[2])
    downgrade(url, "0004")
    assert "unsure" not in _columns(url, "steps")
    assert [_rows(url, q) for q in (steps, candidates, failures)] == before
    upgrade_to_head(url)
    assert [_rows(url, q) for q in (steps, candidates, failures)] == before
    assert {unsure for (unsure,) in _rows(url, "SELECT unsure FROM steps")} == {0}


def _columns(url: str, table: str) -> set[str]:
    engine = create_db_engine(url)
    try:
        return {c["name"] for c in inspect(engine).get_columns(table)}
    finally:
        engine.dispose()


def test_0006_adds_the_step_reviews_and_downgrading_drops_only_them(tmp_path: Path) -> None:
    """Reviews refer to steps (ON DELETE CASCADE) and labellers; dropping the table keeps both."""
    url = f"sqlite:///{tmp_path / 'm.db'}"
    upgrade_to_head(url)
    engine = create_db_engine(url)
    try:
        with create_session_factory(engine)() as session:
            populate(session)
            step, other = session.scalars(select(Step).where(Step.action.is_not(None)).limit(2)).all()
            bob = session.scalars(select(Labeler).where(Labeler.name == "bob")).one()
            session.add_all([StepReview(step_id=step.id, reviewer_id=bob.id, verdict=ReviewVerdict.REJECTED,
                                        reason="wrong end"),
                             StepReview(step_id=other.id, reviewer_id=bob.id, verdict=ReviewVerdict.ACCEPTED)])
            session.commit()
            session.delete(step)  # the app's engine enforces foreign keys: the step's review goes with it
            session.commit()
            assert [r.step_id for r in session.scalars(select(StepReview))] == [other.id]
    finally:
        engine.dispose()
    steps = "SELECT id, execution_id, \"index\", action FROM steps ORDER BY id"
    before = _rows(url, steps)
    downgrade(url, "0005")
    assert "step_reviews" not in _tables(url) and _rows(url, steps) == before
    upgrade_to_head(url)
    assert _rows(url, "SELECT count(*) FROM step_reviews") == [(0,)] and _diffs(url) == []


def test_0007_gives_every_execution_the_digest_of_its_start_state(tmp_path: Path) -> None:
    """Old executions get their start digest from the stored initial state; rebuilding the
    executions table both ways keeps the executions and their steps (ON DELETE CASCADE)."""
    url = _populated_at_head(tmp_path)
    executions = "SELECT id, task, seed, status FROM executions ORDER BY id"
    steps = "SELECT id, execution_id, \"index\", action FROM steps ORDER BY id"
    digests = "SELECT id, start_digest FROM executions ORDER BY id"
    before = [_rows(url, q) for q in (executions, steps)]
    made = _rows(url, digests)
    assert len(before[1]) > 5 and all(d is not None for _, d in made)
    downgrade(url, "0006")
    assert "start_digest" not in _columns(url, "executions")
    assert [_rows(url, q) for q in (executions, steps)] == before
    upgrade_to_head(url)
    assert [_rows(url, q) for q in (executions, steps)] == before
    assert _rows(url, digests) == made  # the backfill computes what the model sets
    engine = create_db_engine(url)
    try:
        with create_session_factory(engine)() as session:
            rows = list(session.scalars(select(Execution)))
            assert all(e.start_digest == start_digest(e.initial_state) for e in rows)
            assert len({e.start_digest for e in rows}) == len(rows)  # populate's starts differ
    finally:
        engine.dispose()
