"""The parameters of the learning job kinds (``train``, ``evaluate``, ``auto_label``), as pydantic models.

``POST /api/jobs`` validates a job's params with these and stores them normalised (defaults filled
in), so that a stored job says exactly what it ran with. ``auto_label`` defaults to what
``knotlab label --auto`` does: a task's own search budget and broadening
(``core.learning.oracle.TASK_ORACLE_DEFAULTS``) unless given.
"""

from __future__ import annotations

import secrets
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from core.learning.features import FeatureSetName


def _check_task(task: str) -> str:
    from core.benchmark.tasks import TASKS

    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; known: {sorted(TASKS)}")
    return task


class TrainParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    task: str = Field(description="Train on the complete executions of this task.")
    features: FeatureSetName = "bias_cost"
    C: float = Field(100.0, gt=0, description="Weight of the margin slacks.")
    D: float = Field(1.0, ge=0, description="Weight of the Bellman residuals.")
    source: Literal["all", "human", "oracle"] = Field("all", description="Whose labels to train on.")
    reviewed: Literal["all", "accepted", "not_rejected"] = Field(
        "all", description="all labels; accepted: only steps a second labeller accepted; not_rejected: all but the "
        "rejected ones (an execution is cut at its first excluded step, keeping only chain equalities).")
    subset_size: int | None = Field(None, ge=1, description="Train on a random subset of this many executions.")
    subset_seed: int = Field(0, ge=0)
    n_landmarks: int = Field(70, ge=1, le=1000, description="Landmark states (landmark feature sets only).")
    landmark_seed: int = Field(0, ge=0)

    @field_validator("task")
    @classmethod
    def _known_task(cls, task: str) -> str:
        return _check_task(task)


class EvaluateParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    task: str
    policy: Literal["nn", "reactive", "lookahead"] = "reactive"
    model_id: int | None = Field(None, ge=1, description="The trained model (reactive, lookahead).")
    model_from_job_id: int | None = Field(
        None, ge=1, description="Evaluate the model this train job produced (instead of model_id)."
    )
    states: str = Field(
        "holdout",
        pattern=r"^(eval|holdout|seed:[0-9]{1,10})$",
        description="The shipped eval or holdout split (first n states), or n states drawn with seed S (seed:S).",
    )
    n: int = Field(20, ge=1, le=100)
    width: int = Field(3, ge=1, le=10, description="Lookahead beam width.")
    depth: int = Field(3, ge=1, le=10, description="Lookahead depth.")
    workers: int | None = Field(None, ge=1, le=64, description="Episode processes (default: all cores).")

    @field_validator("task")
    @classmethod
    def _known_task(cls, task: str) -> str:
        return _check_task(task)

    @model_validator(mode="after")
    def _one_model(self) -> EvaluateParams:
        if self.model_id is not None and self.model_from_job_id is not None:
            raise ValueError("give model_id or model_from_job_id, not both")
        return self


def _fresh_seed() -> int:
    from core.benchmark.tasks import EVAL_SEED, HOLDOUT_SEED

    while True:
        seed = secrets.randbelow(2**31)
        if seed not in (EVAL_SEED, HOLDOUT_SEED):
            return seed


class AutoLabelParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    task: str
    n: int = Field(ge=1, le=200, description="Executions to label.")
    # Filled in when the job is enqueued, so that a rerun labels the same starts.
    seed: int = Field(
        default_factory=_fresh_seed,
        ge=0,
        lt=2**31,
        description="Seed of the perturbed starts, as `knotlab label --auto --seed` (default: a fresh one); "
        "never the eval/holdout seeds.",
    )
    start: Literal["perturbed", "library"] = Field(
        "perturbed",
        description="perturbed: benchmark-style perturbations of library starts; library: the library's "
        "step-0 start states themselves, in turn.",
    )
    start_segment: str | None = Field(
        None,
        max_length=128,
        description="Start from this library segment's start state (perturbed or as is) rather than the "
        "step-0 demonstrations' ones.",
    )
    labeler: Literal["expert", "search", "oracle"] = Field(
        "expert", description="expert: the best of the cheapest candidates, judged by rollouts, in rounds (as "
        "`knotlab label --auto`); search: the path lookahead with the Q-model guide_model_id takes to the knot "
        "(`--labeler search`); oracle: the older depth-first search.")
    n_candidates: int | None = Field(None, ge=1, le=100, description="Candidates simulated per state (expert 10, "
                                     "oracle 8).")
    rollouts: int | None = Field(None, ge=0, le=20, description="Expert: intermediate candidates judged by a "
                                 "rollout (default 3).")
    rounds: int | None = Field(None, ge=0, le=200, description="Expert: rounds of this many executions, each after "
                               "the first judged by and starting where a model of the earlier rounds goes wrong "
                               "(default 30; 0: one round).")
    max_simulations: int | None = Field(
        None, ge=1, le=1000, description="Simulations per execution's search (default: the task's, as "
        "`knotlab label --auto`; overhand 30, figure_eight 20).")
    broaden: str | None = Field(
        None, pattern=r"^(\d{1,3}(,\d{1,3}){0,3})?$",
        description="Narrower search passes first, e.g. 2,4 candidates per state (iterative broadening; helps the "
        "figure-eight); empty: one pass (default: the task's, as `knotlab label --auto`; figure_eight 2,4).")
    guide_model_id: int | None = Field(
        None, ge=1, description="Oracle: order each state's candidates by the Q-values of this trained model (of "
        "the task and library being labelled, e.g. trained on earlier labels; default: registration cost). "
        "Search (required): the Q-model of the teacher's lookahead (e.g. bias_cost_landmarks, C 100, D 100).")
    width: int | None = Field(None, ge=1, le=10, description="Search: the lookahead's beam width (default 3).")
    depth: int | None = Field(None, ge=1, le=10, description="Search: the lookahead's depth (default 3).")
    workers: int | None = Field(None, ge=1, le=64, description="Labelling processes (default: all cores).")

    def oracle_params(self, guide: str = "") -> Any:
        """The ``core.learning.oracle.OracleParams`` of this job (``guide``: a QModel's JSON)."""
        from core.learning.oracle import OracleParams

        assert self.max_simulations is not None and self.broaden is not None  # filled in by validation
        return OracleParams(n_candidates=self.n_candidates or 8, max_simulations=self.max_simulations,
                            broaden=OracleParams.parse_broaden(self.broaden), guide=guide)

    def search_params(self, model: str) -> Any:
        """The ``core.learning.search_teacher.SearchTeacherParams`` of this job (``model``: a QModel's JSON)."""
        from core.learning.search_teacher import SearchTeacherParams

        return SearchTeacherParams(model=model, width=self.width or 3, depth=self.depth or 3)

    def expert_params(self) -> Any:
        """The ``core.learning.expert.ExpertParams`` of this job (the defaults of ``knotlab label --auto``)."""
        from core.learning.expert import ExpertParams

        return ExpertParams(n_candidates=10 if self.n_candidates is None else self.n_candidates,
                            n_rollouts=3 if self.rollouts is None else self.rollouts)

    @field_validator("task")
    @classmethod
    def _known_task(cls, task: str) -> str:
        return _check_task(task)

    @field_validator("seed")
    @classmethod
    def _not_a_benchmark_seed(cls, seed: int) -> int:
        from core.benchmark.tasks import EVAL_SEED, HOLDOUT_SEED

        if seed in (EVAL_SEED, HOLDOUT_SEED):
            raise ValueError(f"seeds {EVAL_SEED} and {HOLDOUT_SEED} draw the evaluation and holdout states")
        return seed

    @model_validator(mode="after")
    def _task_defaults_and_valid_search(self) -> AutoLabelParams:
        from core.learning.expert import ROUND_SIZE
        from core.learning.oracle import TASK_ORACLE_DEFAULTS

        if self.labeler == "search":
            given = [name for name in ("n_candidates", "rollouts", "rounds", "max_simulations", "broaden")
                     if getattr(self, name) is not None]
            if given:
                raise ValueError(f"{', '.join(given)}: not options of the search labeler (it has guide_model_id, "
                                 "width, depth)")
            if self.guide_model_id is None:
                raise ValueError("the search labeler needs guide_model_id: the Q-model of its lookahead")
            return self
        given = [name for name in ("width", "depth") if getattr(self, name) is not None]
        if given:
            raise ValueError(f"{', '.join(given)}: options of the search labeler (labeler='search')")
        if self.labeler == "expert":
            given = [name for name in ("max_simulations", "broaden", "guide_model_id")
                     if getattr(self, name) is not None]
            if given:
                raise ValueError(f"{', '.join(given)}: options of the oracle labeler (labeler='oracle')")
            if self.rounds is None:
                self.rounds = ROUND_SIZE
            return self
        if self.rollouts is not None or self.rounds is not None:
            raise ValueError("rollouts, rounds: options of the expert labeler")
        default = TASK_ORACLE_DEFAULTS.get(self.task)
        if self.max_simulations is None:
            self.max_simulations = default.max_simulations if default is not None else 30
        if self.broaden is None:
            self.broaden = default.broaden if default is not None else ""
        self.oracle_params()  # ValueError (-> 422) on a broadening that does not grow to n_candidates
        return self


__all__ = ["AutoLabelParams", "EvaluateParams", "FeatureSetName", "TrainParams"]
