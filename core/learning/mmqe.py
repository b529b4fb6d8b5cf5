"""Max-margin Q-function estimation (MMQE; paper §IV-C, docs/design.md §7).

A linear approximate Q-function ``Q(s, a) = w0 + w . phi(s, a)`` is learnt from labelled executions:
the expert's action must beat every other action by a structured margin (Eq. 7), and the Q-values
of the expert's choices along an execution must satisfy the Bellman equations of the
demonstration MDP (Eq. 8; cost ``step_cost`` per step, reward ``goal_value`` at the knot). States
the expert marked as failures (dead ends) must have low value for every action.

Index letters: a = action, m = feature, s = labelled state (all executions flattened in order),
k = margin constraint (a state's non-expert action with a finite margin), t = Bellman equality,
f = failure state, r = failure constraint (a failure state's action).

The quadratic programme (``variant="mmqe"``)::

    minimise   ||w||^2 + C sum_s xi_s + D sum_t |nu_t| + F sum_f zeta_f
    subject to w.phi(s, a*) >= w.phi(s, a') + m(s, a*, a') - xi_s    every s, a' != a*, m finite
               w.phi(s_t, a_t) = -step_cost + w.phi(s_t+1, a_t+1) + nu_t    consecutive states
               w0 + w.phi(s_n, a_n) = goal_value - step_cost + nu_n   last state, if it reached the goal
               w0 + w.phi(s_f, a) <= failure_value + zeta_f          every failure f, every a
               xi >= 0, zeta >= 0

with ``F = params.failure_weight`` (``None``: F = D). ``variant="max_margin"`` keeps only the
first line (the structured max-margin problem of §III-C, Eq. 3), ignoring failures.

Choices, where the paper leaves room (see also docs of :class:`MMQEParams`):

- Goal step. Eq. 8 ties only consecutive labelled pairs (i = 1..n_j - 1) while Eq. 6 sums |nu| over
  i = 1..n_j; the extra term is the goal equality, as in the authors' code and docs/design.md §7:
  the last labelled action reaches the knot, so its Q is -1 + 10 = 9, penalised with D like the
  others. An execution with ``reached_goal=False`` (e.g. cut at the step limit) gets only the
  chain equalities.
- Failures. One slack per failure state, shared by its actions (the constraint is on the state's
  best action), weighted like the Bellman residuals (the authors' code scales dead-end slacks by D)
  unless ``failure_weight`` is set.
- Offset w0. The paper writes Q(s, a; w0, w); in the authors' code w0 appears only in the margin
  constraints, where it cancels, so it is effectively absent. Our features carry an action-bias
  one-hot, so a constant is expressible through regularised weights. Default: no offset
  (``fit_offset=False``). ``fit_offset=True`` adds an unregularised scalar, which only the goal and
  failure constraints determine (it cancels in margins and chain equalities).
- Solving. The ~90,000 margin constraints are stacked into one sparse matrix. With
  ``strategy="working_set"`` (default) the QP is solved on a growing subset of margin and failure
  rows until the solution satisfies every row within ``tol``; since the subset problem is a
  relaxation, its solution is then optimal for the full problem (up to ``tol``). ``"full"`` hands
  every row to the solver at once.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal, NamedTuple, cast

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

Variant = Literal["mmqe", "max_margin"]
SolverName = Literal["CLARABEL", "OSQP", "SCS"]
Strategy = Literal["working_set", "full"]


# ----------------------------------------------------------------------------------------------
# Data


def _as_phi_am(phi_am: Any, what: str) -> np.ndarray:
    phi = np.asarray(phi_am, dtype=np.float64)
    if phi.ndim != 2 or phi.shape[0] < 1 or phi.shape[1] < 1:
        raise ValueError(f"{what}: phi_am must have shape (A, M) with A, M >= 1, got {phi.shape}")
    if not np.all(np.isfinite(phi)):
        raise ValueError(f"{what}: phi_am contains NaN or inf")
    return phi


@dataclass(frozen=True, eq=False)
class LabelledState:
    """One labelled state: features ``phi_am`` (A, M) of all A actions, the expert's action
    ``a_star`` and margins ``margin_a`` (A,) = m(s, a*, a') in metres. A may differ between
    states; M (the feature map) may not.

    ``margin_a[a_star]`` must be 0 (or NaN); a NaN margin excludes that action from the
    constraints (e.g. an action whose transfer could not be evaluated); finite margins are >= 0.
    """

    phi_am: np.ndarray
    a_star: int
    margin_a: np.ndarray

    def __post_init__(self) -> None:
        phi = _as_phi_am(self.phi_am, "LabelledState")
        n_actions = phi.shape[0]
        if isinstance(self.a_star, bool) or not isinstance(self.a_star, int | np.integer):
            raise ValueError(f"a_star must be an int, got {type(self.a_star).__name__}")
        a_star = int(self.a_star)
        if not 0 <= a_star < n_actions:
            raise ValueError(f"a_star = {a_star} out of range for {n_actions} actions")
        margin = np.asarray(self.margin_a, dtype=np.float64)
        if margin.shape != (n_actions,):
            raise ValueError(f"margin_a must have shape ({n_actions},), got {margin.shape}")
        finite = ~np.isnan(margin)
        if np.any(np.isinf(margin)) or np.any(margin[finite] < 0):
            raise ValueError("margin_a entries must be >= 0 and finite, or NaN (excluded)")
        if finite[a_star] and margin[a_star] != 0.0:
            raise ValueError(f"margin_a[a_star] must be 0 (or NaN), got {margin[a_star]}")
        object.__setattr__(self, "phi_am", phi)
        object.__setattr__(self, "a_star", a_star)
        object.__setattr__(self, "margin_a", margin)

    @property
    def n_actions(self) -> int:
        return int(self.phi_am.shape[0])

    @property
    def n_features(self) -> int:
        return int(self.phi_am.shape[1])


@dataclass(frozen=True, eq=False)
class LabelledExecution:
    """A labelled execution: its states in chronological order. ``reached_goal`` says whether the
    last state's expert action tied the knot (then that step gets the goal equality)."""

    states: tuple[LabelledState, ...]
    reached_goal: bool = True

    def __post_init__(self) -> None:
        states = tuple(self.states)
        if not states:
            raise ValueError("a labelled execution needs at least one state")
        if not all(isinstance(s, LabelledState) for s in states):
            raise ValueError("LabelledExecution.states must hold LabelledState objects")
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "reached_goal", bool(self.reached_goal))


@dataclass(frozen=True, eq=False)
class FailureState:
    """A state the expert marked as a failure: features ``phi_am`` (A, M) of all its actions."""

    phi_am: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "phi_am", _as_phi_am(self.phi_am, "FailureState"))


@dataclass(frozen=True)
class MMQEParams:
    """Hyperparameters of the MMQE / max-margin QP.

    - ``C``: weight of the margin slacks (one per labelled state); ``D``: weight of the absolute
      Bellman residuals. Paper's tuned values: C=100, D=1 (reactive), D=100 (lookahead).
    - ``variant``: ``"mmqe"`` or ``"max_margin"`` (margins only: no Bellman, goal or failure terms).
    - ``step_cost``, ``goal_value``, ``failure_value``: the MDP's numbers (the goal equality is
      Q = goal_value - step_cost; failures Q <= failure_value).
    - ``failure_weight``: weight of the failure slacks (one per failure state); ``None`` = D.
    - ``fit_offset``: add an unregularised scalar w0 to Q (default no; see module docstring).
      It is fitted only when goal equalities are in the QP (mmqe, D > 0, some execution reached
      the goal); otherwise w0 = 0.
    - ``solver``: cvxpy solver name. Only Clarabel (interior point, run on one thread) is verified
      at the paper's scale; OSQP stops at its iteration limit there and SCS is ~10x slower and
      less accurate (relative objective error ~1e-5). ``strategy``: ``"working_set"`` or ``"full"``; ``tol``:
      largest margin / failure violation beyond the slacks accepted by the working-set loop.
    """

    C: float = 100.0
    D: float = 1.0
    variant: Variant = "mmqe"
    step_cost: float = 1.0
    goal_value: float = 10.0
    failure_value: float = -10.0
    failure_weight: float | None = None
    fit_offset: bool = False
    solver: SolverName = "CLARABEL"
    strategy: Strategy = "working_set"
    tol: float = 1e-6

    def __post_init__(self) -> None:
        for name in ("C", "D", "step_cost", "goal_value", "failure_value", "tol"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"MMQEParams.{name} must be finite, got {value}")
        if self.C <= 0 or self.D < 0:
            raise ValueError(f"need C > 0 and D >= 0, got C={self.C}, D={self.D}")
        if self.failure_weight is not None and not (math.isfinite(self.failure_weight) and self.failure_weight >= 0):
            raise ValueError(f"failure_weight must be None or a finite value >= 0, got {self.failure_weight}")
        if self.variant not in ("mmqe", "max_margin"):
            raise ValueError(f"variant must be 'mmqe' or 'max_margin', got {self.variant!r}")
        if self.solver not in ("CLARABEL", "OSQP", "SCS"):
            raise ValueError(f"solver must be CLARABEL, OSQP or SCS, got {self.solver!r}")
        if self.strategy not in ("working_set", "full"):
            raise ValueError(f"strategy must be 'working_set' or 'full', got {self.strategy!r}")
        if self.tol <= 0:
            raise ValueError(f"tol must be > 0, got {self.tol}")

    @property
    def failure_slack_weight(self) -> float:
        return self.D if self.failure_weight is None else self.failure_weight

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> MMQEParams:
        return cls(**dict(d))


# ----------------------------------------------------------------------------------------------
# The assembled problem


@dataclass(frozen=True, eq=False)
class _Problem:
    """All constraint rows as matrices. Margin rows: ``g_km @ w + xi[state_k] >= h_k``. Bellman
    rows: ``b_tm @ w + w0 * terminal_t - nu_t = b_t``. Failure rows: ``f_rm @ w + w0 <=
    failure_value + zeta[failure_r]``."""

    n_features: int
    n_states: int
    n_failures: int
    g_km: sp.csr_matrix
    h_k: np.ndarray
    state_k: np.ndarray
    b_tm: sp.csr_matrix
    b_t: np.ndarray
    terminal_t: np.ndarray
    f_rm: sp.csr_matrix
    failure_r: np.ndarray


def _stack(blocks: list[sp.csr_matrix], n_features: int) -> sp.csr_matrix:
    if not blocks:
        return sp.csr_matrix((0, n_features))
    return sp.csr_matrix(sp.vstack(blocks, format="csr"))


def assemble(
    executions: Sequence[LabelledExecution], failures: Sequence[FailureState], params: MMQEParams
) -> _Problem:
    states = [s for ex in executions for s in ex.states]
    if not states:
        raise ValueError("fit_mmqe needs at least one labelled execution")
    n_features = states[0].n_features
    for i, s in enumerate(states):
        if s.n_features != n_features:
            raise ValueError(f"labelled state {i} has {s.n_features} features, state 0 has {n_features}")
    for i, f in enumerate(failures):
        if f.phi_am.shape[1] != n_features:
            raise ValueError(f"failure state {i} has {f.phi_am.shape[1]} features, expected {n_features}")

    g_blocks, h_parts, state_parts = [], [], []
    for i_s, s in enumerate(states):
        keep_a = ~np.isnan(s.margin_a)
        keep_a[s.a_star] = False
        if not keep_a.any():
            continue
        # Exact zeros (features equal across actions, e.g. landmarks) vanish in the sparse matrix.
        g_blocks.append(sp.csr_matrix(s.phi_am[s.a_star][None, :] - s.phi_am[keep_a]))
        h_parts.append(s.margin_a[keep_a])
        state_parts.append(np.full(int(keep_a.sum()), i_s, dtype=np.int64))
    g_km = _stack(g_blocks, n_features)
    h_k = np.concatenate(h_parts) if h_parts else np.zeros(0)
    state_k = np.concatenate(state_parts) if state_parts else np.zeros(0, dtype=np.int64)

    b_rows: list[np.ndarray] = []
    b_t: list[float] = []
    terminal_t: list[bool] = []
    f_blocks: list[sp.csr_matrix] = []
    failure_parts: list[np.ndarray] = []
    if params.variant == "mmqe":
        for ex in executions:
            chosen = [s.phi_am[s.a_star] for s in ex.states]
            for t in range(len(chosen) - 1):
                b_rows.append(chosen[t] - chosen[t + 1])
                b_t.append(-params.step_cost)
                terminal_t.append(False)
            if ex.reached_goal:
                b_rows.append(chosen[-1])
                b_t.append(params.goal_value - params.step_cost)
                terminal_t.append(True)
        for i_f, f in enumerate(failures):
            f_blocks.append(sp.csr_matrix(f.phi_am))
            failure_parts.append(np.full(f.phi_am.shape[0], i_f, dtype=np.int64))
    b_tm = sp.csr_matrix(np.array(b_rows)) if b_rows else sp.csr_matrix((0, n_features))
    return _Problem(
        n_features=n_features,
        n_states=len(states),
        n_failures=len(failures) if params.variant == "mmqe" else 0,
        g_km=g_km,
        h_k=h_k,
        state_k=state_k,
        b_tm=b_tm,
        b_t=np.array(b_t, dtype=np.float64),
        terminal_t=np.array(terminal_t, dtype=bool),
        f_rm=_stack(f_blocks, n_features),
        failure_r=np.concatenate(failure_parts) if failure_parts else np.zeros(0, dtype=np.int64),
    )


def _selector(index_k: np.ndarray, n_cols: int) -> sp.csr_matrix:
    """(len(index_k), n_cols) matrix with a 1 at (k, index_k[k]): picks each row's slack."""
    n = len(index_k)
    return sp.csr_matrix((np.ones(n), (np.arange(n), index_k)), shape=(n, n_cols))


# ----------------------------------------------------------------------------------------------
# Solving


@dataclass(frozen=True, eq=False)
class MMQESolution:
    """The QP's solution. ``xi_s`` (S,) margin slacks in state order (executions flattened),
    ``nu_t`` (T,) Bellman residuals (per execution: its chain equalities, then its goal
    equality), ``zeta_f`` (F,) failure slacks; ``objective`` is the solver's value of the last
    QP solved. Times in seconds: ``solve_time_s`` summed over solver calls, ``wall_time_s`` for the
    whole fit including assembly."""

    weights_m: np.ndarray
    offset: float
    xi_s: np.ndarray
    nu_t: np.ndarray
    zeta_f: np.ndarray
    objective: float
    status: str
    solver: str
    strategy: str
    n_rounds: int
    n_margin_constraints: int
    n_margin_rows_used: int
    n_bellman: int
    n_failure_constraints: int
    n_failure_rows_used: int
    solve_time_s: float
    wall_time_s: float


_ACCEPTED_STATUS = ("optimal", "optimal_inaccurate")


class _SubsetResult(NamedTuple):
    w_m: np.ndarray
    offset: float
    xi_s: np.ndarray
    nu_t: np.ndarray
    zeta_f: np.ndarray
    objective: float
    status: str
    solve_time_s: float


def _solve_subset(prob: _Problem, params: MMQEParams, rows_k: np.ndarray, rows_r: np.ndarray) -> _SubsetResult:
    """Solve the QP restricted to margin rows ``rows_k`` and failure rows ``rows_r``."""
    w = cp.Variable(prob.n_features)
    xi = cp.Variable(prob.n_states, nonneg=True)
    objective: Any = cp.sum_squares(w) + params.C * cp.sum(xi)
    constraints = []
    if len(rows_k):
        constraints.append(
            prob.g_km[rows_k] @ w + _selector(prob.state_k[rows_k], prob.n_states) @ xi >= prob.h_k[rows_k]
        )
    # w0 is pinned only by goal equalities (it cancels elsewhere, and failures bound it one way).
    use_offset = params.fit_offset and params.variant == "mmqe" and params.D > 0 and bool(prob.terminal_t.any())
    w0: Any = cp.Variable() if use_offset else 0.0
    nu = None
    if params.variant == "mmqe" and params.D > 0 and prob.b_tm.shape[0]:
        nu = cp.Variable(prob.b_tm.shape[0])
        objective = objective + params.D * cp.norm1(nu)
        constraints.append(prob.b_tm @ w + w0 * prob.terminal_t.astype(float) - nu == prob.b_t)
    zeta = None
    weight_f = params.failure_slack_weight
    if prob.n_failures and weight_f > 0:
        zeta = cp.Variable(prob.n_failures, nonneg=True)
        objective = objective + weight_f * cp.sum(zeta)
        if len(rows_r):
            constraints.append(
                prob.f_rm[rows_r] @ w + w0
                <= params.failure_value + _selector(prob.failure_r[rows_r], prob.n_failures) @ zeta
            )
    problem = cp.Problem(cp.Minimize(objective), constraints)
    # One thread: the machine is shared, and a serial factorisation gives bitwise-repeatable weights.
    options: dict[str, Any] = {"max_threads": 1} if params.solver == "CLARABEL" else {}
    problem.solve(solver=params.solver, **options)
    if problem.status not in _ACCEPTED_STATUS or w.value is None:
        raise RuntimeError(f"MMQE QP not solved: solver {params.solver} returned status {problem.status!r}")
    w_m = np.asarray(w.value, dtype=np.float64)
    offset = float(w0.value) if use_offset else 0.0
    xi_s = np.maximum(np.asarray(xi.value, dtype=np.float64), 0.0)
    # Without a nu variable (D = 0 or no Bellman rows) the residuals are what w implies.
    nu_t = np.asarray(nu.value, dtype=np.float64) if nu is not None else bellman_residuals(prob, w_m, offset)
    if zeta is not None:
        zeta_f = np.maximum(np.asarray(zeta.value, dtype=np.float64), 0.0)
    else:  # unweighted failures constrain nothing: report the slack w implies
        zeta_f = failure_hinge(prob, w_m, offset, params.failure_value)
    solve_time = float(problem.solver_stats.solve_time or 0.0)
    value = problem.value
    assert value is not None
    return _SubsetResult(w_m, offset, xi_s, nu_t, zeta_f, float(cast(float, value)), str(problem.status), solve_time)


def bellman_residuals(prob: _Problem, w_m: np.ndarray, offset: float) -> np.ndarray:
    return np.asarray(prob.b_tm @ w_m + offset * prob.terminal_t - prob.b_t, dtype=np.float64)


def failure_hinge(prob: _Problem, w_m: np.ndarray, offset: float, failure_value: float) -> np.ndarray:
    """Per failure state, how far its best action's Q exceeds ``failure_value`` (>= 0)."""
    hinge_f = np.zeros(prob.n_failures)
    if prob.n_failures:
        np.maximum.at(hinge_f, prob.failure_r, prob.f_rm @ w_m + offset - failure_value)
    return hinge_f


def _top_violations(violation: np.ndarray, group: np.ndarray, per_group: int, tol: float) -> np.ndarray:
    """Row indices with ``violation > tol``, at most ``per_group`` per group (largest first)."""
    bad = np.flatnonzero(violation > tol)
    if len(bad) == 0:
        return bad
    order = bad[np.lexsort((-violation[bad], group[bad]))]  # by group, then worst first
    g = group[order]
    starts = np.r_[0, np.flatnonzero(np.diff(g)) + 1]
    rank = np.arange(len(order)) - np.repeat(starts, np.diff(np.r_[starts, len(order)]))
    return np.sort(order[rank < per_group])


# Working-set sizes: rows seeded per state (largest margins: the most violated ones at w = 0) and
# rows added per state and round. Measured on the realistic benchmark (benchmarks/mmqe_speed.py).
_SEED_PER_STATE = 1
_ADD_PER_GROUP = 5
_MAX_ROUNDS = 50


def solve_mmqe(
    executions: Sequence[LabelledExecution],
    failures: Sequence[FailureState] = (),
    *,
    params: MMQEParams,
) -> MMQESolution:
    """Solve the MMQE (or max-margin) QP; see the module docstring for the programme."""
    t_start = time.perf_counter()
    prob = assemble(executions, failures, params)
    n_k, n_r = len(prob.h_k), len(prob.failure_r)
    use_failures = prob.n_failures > 0 and params.failure_slack_weight > 0
    all_r = np.arange(n_r) if use_failures else np.zeros(0, dtype=np.int64)
    if params.strategy == "full" or n_k + n_r == 0:
        rows_k, rows_r = np.arange(n_k), all_r
    else:
        rows_k = _top_violations(prob.h_k + 1.0, prob.state_k, _SEED_PER_STATE, 0.0)
        rows_r = np.zeros(0, dtype=np.int64)
    solve_time = 0.0
    n_rounds = 0
    while True:
        res = _solve_subset(prob, params, rows_k, rows_r)
        solve_time += res.solve_time_s
        n_rounds += 1
        if len(rows_k) == n_k and len(rows_r) == len(all_r):
            break  # every row was in the QP
        viol_k = prob.h_k - prob.g_km @ res.w_m - res.xi_s[prob.state_k]
        viol_k[rows_k] = -np.inf
        add_k = _top_violations(viol_k, prob.state_k, _ADD_PER_GROUP, params.tol)
        add_r = np.zeros(0, dtype=np.int64)
        if use_failures:
            viol_r = prob.f_rm @ res.w_m + res.offset - params.failure_value - res.zeta_f[prob.failure_r]
            viol_r[rows_r] = -np.inf
            add_r = _top_violations(viol_r, prob.failure_r, _ADD_PER_GROUP, params.tol)
        if len(add_k) == 0 and len(add_r) == 0:
            break  # the relaxation's solution is feasible, hence optimal
        if n_rounds >= _MAX_ROUNDS:  # not seen in practice; the full QP is the safe answer
            rows_k, rows_r = np.arange(n_k), all_r
        else:
            rows_k, rows_r = np.union1d(rows_k, add_k), np.union1d(rows_r, add_r)
    return MMQESolution(
        weights_m=res.w_m,
        offset=res.offset,
        xi_s=res.xi_s,
        nu_t=res.nu_t,
        zeta_f=res.zeta_f,
        objective=res.objective,
        status=res.status,
        solver=params.solver,
        strategy=params.strategy,
        n_rounds=n_rounds,
        n_margin_constraints=n_k,
        n_margin_rows_used=len(rows_k),
        n_bellman=int(prob.b_tm.shape[0]),
        n_failure_constraints=n_r,
        n_failure_rows_used=len(rows_r),
        solve_time_s=solve_time,
        wall_time_s=time.perf_counter() - t_start,
    )
