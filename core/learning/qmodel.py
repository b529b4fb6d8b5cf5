"""A trained linear Q-function (``QModel``, saved as JSON), fitting it with MMQE and checking it against
labels (``core.learning.mmqe`` holds the problem and its solver).

Index letters: a = action, m = feature.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from core.learning.mmqe import (
    FailureState,
    LabelledExecution,
    MMQEParams,
    MMQESolution,
    assemble,
    bellman_residuals,
    failure_hinge,
    solve_mmqe,
)

MODEL_FORMAT = "knotlab.qmodel"
MODEL_FORMAT_VERSION = 1



def _to_jsonable(value: Any, where: str = "provenance") -> Any:
    """Plain JSON types from nested dicts / lists / tuples / numpy scalars and arrays."""
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, float):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return _to_jsonable(value.tolist(), where)
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"{where}: keys must be strings, got {k!r}")
            out[k] = _to_jsonable(v, f"{where}.{k}")
        return out
    if isinstance(value, list | tuple):
        return [_to_jsonable(v, where) for v in value]
    raise TypeError(f"{where}: cannot store a {type(value).__name__} as JSON")


@dataclass(frozen=True, eq=False)
class QModel:
    """A learnt linear Q-function: ``Q(s, a) = offset + weights_m . phi(s, a)``.

    ``weights_m`` (M,); ``feature_names`` (M names) or None; ``params`` the hyperparameters it
    was trained with; ``provenance`` free JSON-able metadata (caller's keys plus, from
    :func:`fit_mmqe`, a ``"fit"`` entry with counts, solver status, objective, times, slack sums).
    Tuples in ``provenance`` come back as lists after a JSON round trip.
    """

    weights_m: np.ndarray
    feature_names: tuple[str, ...] | None
    params: MMQEParams
    offset: float = 0.0
    provenance: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        weights = np.asarray(self.weights_m, dtype=np.float64)
        if weights.ndim != 1 or len(weights) < 1:
            raise ValueError(f"weights_m must have shape (M,), got {weights.shape}")
        if not np.all(np.isfinite(weights)) or not math.isfinite(self.offset):
            raise ValueError("weights_m and offset must be finite")
        names = None if self.feature_names is None else tuple(str(n) for n in self.feature_names)
        if names is not None and len(names) != len(weights):
            raise ValueError(f"{len(names)} feature names for {len(weights)} weights")
        object.__setattr__(self, "weights_m", weights)
        object.__setattr__(self, "feature_names", names)
        object.__setattr__(self, "offset", float(self.offset))
        object.__setattr__(self, "provenance", dict(self.provenance))

    @property
    def n_features(self) -> int:
        return len(self.weights_m)

    def q_values(self, phi_am: np.ndarray) -> np.ndarray:
        """Q-values (A,) of the A actions whose features are ``phi_am`` (A, M)."""
        phi = np.asarray(phi_am, dtype=np.float64)
        if phi.ndim != 2 or phi.shape[1] != self.n_features:
            raise ValueError(f"phi_am must have shape (A, {self.n_features}), got {phi.shape}")
        return np.asarray(phi @ self.weights_m + self.offset, dtype=np.float64)

    def best_action(self, phi_am: np.ndarray) -> int:
        """Index of the action with the largest Q; ties go to the lowest index."""
        q_a = self.q_values(phi_am)
        if len(q_a) == 0:
            raise ValueError("best_action needs at least one action")
        if not np.all(np.isfinite(q_a)):
            raise ValueError("non-finite Q-values: features contain NaN or inf")
        return int(np.argmax(q_a))  # argmax returns the first maximum

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict; floats are Python floats, which ``json`` writes round-trip exactly."""
        return {
            "format": MODEL_FORMAT,
            "format_version": MODEL_FORMAT_VERSION,
            "weights_m": [float(x) for x in self.weights_m],
            "offset": self.offset,
            "feature_names": None if self.feature_names is None else list(self.feature_names),
            "params": self.params.to_dict(),
            "provenance": _to_jsonable(self.provenance),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> QModel:
        if d.get("format") != MODEL_FORMAT:
            raise ValueError(f"not a {MODEL_FORMAT} dict (format = {d.get('format')!r})")
        if d.get("format_version") != MODEL_FORMAT_VERSION:
            raise ValueError(f"unsupported {MODEL_FORMAT} version {d.get('format_version')!r}")
        names = d.get("feature_names")
        return cls(
            weights_m=np.array(d["weights_m"], dtype=np.float64),
            feature_names=None if names is None else tuple(names),
            params=MMQEParams.from_dict(d["params"]),
            offset=float(d.get("offset", 0.0)),
            provenance=dict(d.get("provenance") or {}),
        )

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), allow_nan=False, indent=1)

    @classmethod
    def from_json(cls, text: str) -> QModel:
        return cls.from_dict(json.loads(text))

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_json() + "\n", encoding="utf-8")

    @classmethod
    def load(cls, path: str | Path) -> QModel:
        return cls.from_json(Path(path).read_text(encoding="utf-8"))


def _fit_summary(solution: MMQESolution, n_executions: int, n_states: int, n_failures: int) -> dict[str, Any]:
    return {
        "n_executions": n_executions,
        "n_states": n_states,
        "n_failures": n_failures,
        "n_margin_constraints": solution.n_margin_constraints,
        "n_margin_rows_used": solution.n_margin_rows_used,
        "n_bellman": solution.n_bellman,
        "n_failure_constraints": solution.n_failure_constraints,
        "n_failure_rows_used": solution.n_failure_rows_used,
        "solver": solution.solver,
        "strategy": solution.strategy,
        "status": solution.status,
        "n_rounds": solution.n_rounds,
        "objective": solution.objective,
        "norm_w_sq": float(solution.weights_m @ solution.weights_m),
        "sum_xi": float(solution.xi_s.sum()),
        "n_states_with_slack": int(np.count_nonzero(solution.xi_s > 1e-6)),
        "sum_abs_nu": float(np.abs(solution.nu_t).sum()),
        "sum_zeta": float(solution.zeta_f.sum()),
        "solve_time_s": solution.solve_time_s,
        "wall_time_s": solution.wall_time_s,
    }


def fit_mmqe(
    executions: Sequence[LabelledExecution],
    failures: Sequence[FailureState] = (),
    *,
    params: MMQEParams,
    feature_names: Sequence[str] | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> QModel:
    """Learn a Q-function from labelled executions (and failure states, ignored by the
    ``max_margin`` variant). ``provenance`` (caller's metadata: task, feature set, label snapshot,
    ...) is stored in the model together with a ``"fit"`` summary of the solve."""
    solution = solve_mmqe(executions, failures, params=params)
    n_states = sum(len(ex.states) for ex in executions)
    summary = _fit_summary(solution, len(executions), n_states, len(failures))
    return QModel(
        weights_m=solution.weights_m,
        feature_names=None if feature_names is None else tuple(feature_names),
        params=params,
        offset=solution.offset,
        provenance={**dict(provenance or {}), "fit": summary},
    )


# ----------------------------------------------------------------------------------------------
# Diagnostics


def constraint_report(
    model: QModel,
    executions: Sequence[LabelledExecution],
    failures: Sequence[FailureState] = (),
    *,
    solution: MMQESolution | None = None,
) -> dict[str, Any]:
    """How well ``model`` satisfies the MMQE constraints on these labels (JSON-able dict).

    From the weights alone: per-state margin hinge (the smallest slack that satisfies the state's
    margin rows; at the optimum it equals the solver's slack), expert top-1 accuracy, Bellman
    residuals (in :class:`MMQESolution` order), failure hinge, and the objective of ``model.params``
    evaluated with these slacks. With ``solution`` (from :func:`solve_mmqe` on the same data and
    params): the largest violation beyond the solver's own slacks (margin and failure rows) and
    the largest ``|residual - nu|`` (how exactly the solver met the equalities).
    """
    params = model.params
    prob = assemble(executions, failures, params)
    w_m, offset = model.weights_m, model.offset
    if prob.n_features != model.n_features:
        raise ValueError(f"labels have {prob.n_features} features, model has {model.n_features}")

    violation_k = prob.h_k - prob.g_km @ w_m  # margin shortfall before slack
    hinge_s = np.zeros(prob.n_states)
    if len(violation_k):
        np.maximum.at(hinge_s, prob.state_k, violation_k)
    states = [s for ex in executions for s in ex.states]
    correct = [model.best_action(s.phi_am) == s.a_star for s in states]

    residual_t = bellman_residuals(prob, w_m, offset)
    chain = ~prob.terminal_t

    hinge_f = failure_hinge(prob, w_m, offset, params.failure_value)
    q_r = prob.f_rm @ w_m + offset

    objective = float(w_m @ w_m) + params.C * float(hinge_s.sum())
    if params.variant == "mmqe":
        objective += params.D * float(np.abs(residual_t).sum())
        objective += params.failure_slack_weight * float(hinge_f.sum())

    def _max(x: np.ndarray) -> float:
        return float(x.max()) if len(x) else 0.0

    report: dict[str, Any] = {
        "n_states": prob.n_states,
        "n_margin_constraints": len(prob.h_k),
        "expert_top1_accuracy": float(np.mean(correct)),
        "margin_max_shortfall": _max(violation_k),
        "margin_sum_hinge": float(hinge_s.sum()),
        "margin_max_hinge": _max(hinge_s),
        "n_states_violated": int(np.count_nonzero(hinge_s > 1e-6)),
        "n_bellman": len(residual_t),
        "bellman_residual_t": [float(x) for x in residual_t],
        "bellman_max_abs": _max(np.abs(residual_t)),
        "bellman_sum_abs": float(np.abs(residual_t).sum()),
        "bellman_chain_mean_abs": float(np.abs(residual_t[chain]).mean()) if chain.any() else 0.0,
        "bellman_goal_mean_abs": float(np.abs(residual_t[~chain]).mean()) if (~chain).any() else 0.0,
        "n_failures": prob.n_failures,
        "failure_max_q": _max(q_r) if len(q_r) else None,
        "failure_sum_hinge": float(hinge_f.sum()),
        "n_failures_violated": int(np.count_nonzero(hinge_f > 1e-6)),
        "objective": objective,
    }
    if solution is not None:
        if len(solution.xi_s) != prob.n_states or len(solution.nu_t) != len(residual_t):
            raise ValueError("solution does not belong to these labels")
        slack_viol_k = violation_k - solution.xi_s[prob.state_k]
        report["margin_max_violation_minus_slack"] = _max(slack_viol_k)
        report["bellman_max_abs_residual_minus_nu"] = _max(np.abs(residual_t - solution.nu_t))
        if prob.n_failures and len(solution.zeta_f) == prob.n_failures:
            report["failure_max_violation_minus_slack"] = _max(
                q_r - params.failure_value - solution.zeta_f[prob.failure_r]
            )
        else:
            report["failure_max_violation_minus_slack"] = 0.0
        report["solver_objective"] = solution.objective
    return report
