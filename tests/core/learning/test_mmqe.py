"""MMQE QP: hand-solved cases, an independent constraint-by-constraint formulation, the
diagnostics, and the model's storage and policy helpers."""

from __future__ import annotations

import json

import cvxpy as cp
import numpy as np
import pytest
from scipy.optimize import minimize

from core.learning.mmqe import FailureState, LabelledExecution, LabelledState, MMQEParams, solve_mmqe
from core.learning.qmodel import QModel, constraint_report, fit_mmqe


def one_state(phi_am, a_star=0, margin_a=None) -> LabelledState:
    phi_am = np.asarray(phi_am, float)
    if margin_a is None:
        margin_a = np.ones(len(phi_am))
        margin_a[a_star] = 0.0
    return LabelledState(phi_am=phi_am, a_star=a_star, margin_a=np.asarray(margin_a, float))


def random_labels(
    seed: int,
    *,
    n_executions: int = 4,
    n_actions: int = 5,
    n_features: int = 6,
    n_failures: int = 2,
    nan_fraction: float = 0.15,
    cut_last: bool = True,
) -> tuple[list[LabelledExecution], list[FailureState]]:
    """Small random labels: varied lengths and action counts, NaN margins, a failure state or
    two, and (``cut_last``) a last execution that did not reach the goal."""
    rng = np.random.default_rng(seed)
    executions = []
    for j in range(n_executions):
        states = []
        for _ in range(int(rng.integers(1, 4))):
            n_a = int(rng.integers(2, n_actions + 1))
            phi_am = rng.normal(size=(n_a, n_features))
            a_star = int(rng.integers(n_a))
            margin_a = rng.uniform(0.0, 1.0, n_a)
            margin_a[rng.random(n_a) < nan_fraction] = np.nan
            margin_a[a_star] = 0.0
            states.append(LabelledState(phi_am=phi_am, a_star=a_star, margin_a=margin_a))
        executions.append(LabelledExecution(states=tuple(states), reached_goal=not (cut_last and j == 0)))
    failures = [FailureState(phi_am=rng.normal(size=(n_actions, n_features))) for _ in range(n_failures)]
    return executions, failures


def plain_reference(executions, failures, params: MMQEParams):
    """The same QP written the obvious way, one cvxpy constraint per row (independent check)."""
    n_features = executions[0].states[0].phi_am.shape[1]
    w = cp.Variable(n_features)
    w0 = cp.Variable() if params.fit_offset else 0.0
    objective = cp.sum_squares(w)
    constraints = []
    chosen = []
    for ex in executions:
        q_chosen = []
        for s in ex.states:
            xi = cp.Variable(nonneg=True)
            objective += params.C * xi
            q = [w0 + s.phi_am[a] @ w for a in range(len(s.phi_am))]
            for a in range(len(s.phi_am)):
                if a != s.a_star and not np.isnan(s.margin_a[a]):
                    constraints.append(q[s.a_star] >= q[a] + s.margin_a[a] - xi)
            q_chosen.append(q[s.a_star])
        chosen.append((q_chosen, ex.reached_goal))
    if params.variant == "mmqe":
        for q_chosen, reached in chosen:
            for t in range(len(q_chosen) - 1):
                nu = cp.Variable()
                objective += params.D * cp.abs(nu)
                constraints.append(q_chosen[t] == -params.step_cost + q_chosen[t + 1] + nu)
            if reached:
                nu = cp.Variable()
                objective += params.D * cp.abs(nu)
                constraints.append(q_chosen[-1] == params.goal_value - params.step_cost + nu)
        for f in failures:
            zeta = cp.Variable(nonneg=True)
            objective += params.failure_slack_weight * zeta
            for a in range(len(f.phi_am)):
                constraints.append(w0 + f.phi_am[a] @ w <= params.failure_value + zeta)
    problem = cp.Problem(cp.Minimize(objective), constraints)
    problem.solve(solver="CLARABEL")
    assert problem.status == "optimal"
    return np.asarray(w.value), (float(w0.value) if params.fit_offset else 0.0), float(problem.value)


def model_of(solution, params: MMQEParams) -> QModel:
    return QModel(weights_m=solution.weights_m, feature_names=None, params=params, offset=solution.offset)


# ---------------------------------------------------------------------------------------------
# Hand-solved problems


def test_max_margin_single_state_closed_form():
    # min ||w||^2 + C xi  s.t.  w.d >= 1 - xi,  d = phi_0 - phi_1 = (1.5, 2), ||d||^2 = 6.25.
    # Slack is worth taking iff C < 2 / ||d||^2 = 0.32; then xi = 1 - C ||d||^2 / 2.
    ex = [LabelledExecution(states=(one_state([[2.0, 1.0], [0.5, -1.0]]),))]
    d = np.array([1.5, 2.0])
    hard = solve_mmqe(ex, params=MMQEParams(C=100.0, variant="max_margin"))
    np.testing.assert_allclose(hard.weights_m, d / 6.25, atol=1e-7)
    assert hard.xi_s[0] == pytest.approx(0.0, abs=1e-7)
    assert hard.objective == pytest.approx(1 / 6.25, rel=1e-7)
    soft = solve_mmqe(ex, params=MMQEParams(C=0.1, variant="max_margin"))
    np.testing.assert_allclose(soft.weights_m, 0.05 * d, atol=1e-7)
    assert soft.xi_s[0] == pytest.approx(0.6875, abs=1e-6)
    assert soft.n_bellman == 0 and len(soft.nu_t) == 0


@pytest.mark.parametrize(
    ("D", "w_expected"),
    [
        (1.0, (0.75, -0.25)),  # margin active: w1 - w2 = 1, 2 w1 + 2 (w1 - 1) - 1 = 0
        (4.0, (2.0, 0.0)),  # goal pull D/2 = 2 already satisfies the margin
        (40.0, (9.0, 0.0)),  # D > 2 * 9: the goal equality holds exactly
    ],
)
def test_mmqe_single_goal_state_closed_form(D, w_expected):
    # Q(s, a*) = w1 must equal 9 (goal); a' has Q = w2, margin 1:
    # min w1^2 + w2^2 + D |w1 - 9|  s.t.  w1 >= w2 + 1  (C large: no slack).
    ex = [LabelledExecution(states=(one_state([[1.0, 0.0], [0.0, 1.0]]),))]
    sol = solve_mmqe(ex, params=MMQEParams(C=100.0, D=D))
    np.testing.assert_allclose(sol.weights_m, w_expected, atol=1e-6)
    assert sol.nu_t[0] == pytest.approx(w_expected[0] - 9.0, abs=1e-6)
    assert sol.xi_s[0] == pytest.approx(0.0, abs=1e-7)
    w = np.array(w_expected)
    assert sol.objective == pytest.approx(w @ w + D * abs(w[0] - 9.0), rel=1e-6)


@pytest.mark.parametrize(("D", "w_expected"), [(100.0, (8.0, 9.0)), (10.0, (2.0, 3.0))])
def test_mmqe_two_step_chain_closed_form(D, w_expected):
    # Two states with one action each (no margin rows); Q_1 = w1, Q_2 = w2:
    # min w1^2 + w2^2 + D |w1 - w2 + 1| + D |w2 - 9|.
    # D = 100: both equalities hold (multipliers 16 and 34 < D) -> (8, 9).
    # D = 10: the chain holds, the goal does not: 4 w2 = 12 -> (2, 3).
    ex = [LabelledExecution(states=(one_state([[1.0, 0.0]]), one_state([[0.0, 1.0]])))]
    sol = solve_mmqe(ex, params=MMQEParams(D=D))
    np.testing.assert_allclose(sol.weights_m, w_expected, atol=1e-6)
    w1, w2 = w_expected
    np.testing.assert_allclose(sol.nu_t, [w1 - w2 + 1.0, w2 - 9.0], atol=1e-6)


def test_failure_state_and_offset_by_hand():
    # One goal state (single action, phi = 1) and one failure state (single action, phi = 1):
    # goal wants w = 9, the failure wants w <= -10. Without an offset they fight:
    # min w^2 + D |w - 9| + D max(0, w + 10): on (-10, 9) the failure slope +D cancels the goal
    # slope -D, leaving w^2: w = 0, failure slack 10.
    goal = [LabelledExecution(states=(one_state([[1.0]]),))]
    fail = [FailureState(phi_am=np.array([[1.0]]))]
    sol = solve_mmqe(goal, fail, params=MMQEParams(D=1.0))
    assert sol.weights_m[0] == pytest.approx(0.0, abs=1e-6)
    assert sol.zeta_f[0] == pytest.approx(10.0, abs=1e-5)
    # A feature that tells them apart (goal phi = (1, 0), failure phi = (0, 1)) satisfies both.
    goal2 = [LabelledExecution(states=(one_state([[1.0, 0.0]]),))]
    fail2 = [FailureState(phi_am=np.array([[0.0, 1.0]]))]
    sol2 = solve_mmqe(goal2, fail2, params=MMQEParams(D=100.0))
    np.testing.assert_allclose(sol2.weights_m, [9.0, -10.0], atol=1e-6)
    # An unregularised offset carries the goal value for free: w = 0, w0 = 9.
    sol3 = solve_mmqe(goal, params=MMQEParams(D=1.0, fit_offset=True))
    assert sol3.weights_m[0] == pytest.approx(0.0, abs=1e-6)
    assert sol3.offset == pytest.approx(9.0, abs=1e-6)
    assert sol3.objective == pytest.approx(0.0, abs=1e-6)
    # ... but not in the max-margin variant, which has no goal: w0 stays 0.
    assert solve_mmqe(goal, params=MMQEParams(variant="max_margin", fit_offset=True)).offset == 0.0


def test_matches_scipy_on_smooth_reformulation():
    # Same QP via SLSQP on (w, xi, nu+, nu-, zeta) with the |nu| split into two nonnegatives.
    executions, failures = random_labels(3, n_executions=2, n_actions=3, n_features=4, n_failures=1)
    params = MMQEParams(C=5.0, D=2.0, failure_weight=3.0)
    sol = solve_mmqe(executions, failures, params=params)
    states = [s for ex in executions for s in ex.states]
    n_m, n_s, n_t, n_f = 4, len(states), len(sol.nu_t), len(failures)
    n_var = n_m + n_s + 2 * n_t + n_f

    def split(x):
        i = np.cumsum([n_m, n_s, n_t, n_t])
        return np.split(x, i)

    def objective(x):
        w, xi, nup, nun, zeta = split(x)
        return w @ w + params.C * xi.sum() + params.D * (nup + nun).sum() + 3.0 * zeta.sum()

    ineq, eq = [], []
    for i_s, s in enumerate(states):
        for a in range(len(s.phi_am)):
            if a != s.a_star and not np.isnan(s.margin_a[a]):
                d, m = s.phi_am[s.a_star] - s.phi_am[a], s.margin_a[a]
                ineq.append(lambda x, d=d, m=m, i=i_s: d @ split(x)[0] - m + split(x)[1][i])
    t = 0
    for ex in executions:
        phis = [s.phi_am[s.a_star] for s in ex.states]
        rows = [(phis[k] - phis[k + 1], -1.0) for k in range(len(phis) - 1)]
        if ex.reached_goal:
            rows.append((phis[-1], 9.0))
        for row, rhs in rows:
            eq.append(lambda x, r=row, b=rhs, t=t: r @ split(x)[0] - b - split(x)[2][t] + split(x)[3][t])
            t += 1
    for i_f, f in enumerate(failures):
        for phi in f.phi_am:
            ineq.append(lambda x, p=phi, i=i_f: -10.0 + split(x)[4][i] - p @ split(x)[0])
    bounds = [(None, None)] * n_m + [(0, None)] * (n_var - n_m)
    result = minimize(
        objective,
        np.zeros(n_var),
        method="SLSQP",
        bounds=bounds,
        constraints=[{"type": "ineq", "fun": f} for f in ineq] + [{"type": "eq", "fun": f} for f in eq],
        options={"ftol": 1e-12, "maxiter": 1000},
    )
    assert result.success, result.message
    assert sol.objective == pytest.approx(result.fun, rel=1e-5)
    np.testing.assert_allclose(sol.weights_m, split(result.x)[0], atol=1e-4)


# ---------------------------------------------------------------------------------------------
# Vectorised formulation against the plain one


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("strategy", ["working_set", "full"])
def test_matches_plain_formulation_on_random_problems(seed, strategy):
    executions, failures = random_labels(seed)
    params = MMQEParams(C=3.0, D=0.7, strategy=strategy, fit_offset=seed % 2 == 1)
    sol = solve_mmqe(executions, failures, params=params)
    w_ref, w0_ref, obj_ref = plain_reference(executions, failures, params)
    assert sol.status == "optimal"
    assert sol.objective == pytest.approx(obj_ref, rel=1e-6, abs=1e-7)
    np.testing.assert_allclose(sol.weights_m, w_ref, atol=1e-5)
    assert sol.offset == pytest.approx(w0_ref, abs=1e-5)


@pytest.mark.parametrize("seed", range(2))
def test_max_margin_variant_matches_plain_and_ignores_failures(seed):
    executions, failures = random_labels(seed + 10)
    params = MMQEParams(C=3.0, variant="max_margin")
    sol = solve_mmqe(executions, failures, params=params)
    w_ref, _, obj_ref = plain_reference(executions, (), params)
    np.testing.assert_allclose(sol.weights_m, w_ref, atol=1e-5)
    assert sol.objective == pytest.approx(obj_ref, rel=1e-6)
    assert sol.n_bellman == 0 and sol.n_failure_constraints == 0


def test_working_set_equals_full_on_a_larger_problem():
    executions, failures = random_labels(7, n_executions=30, n_actions=40, n_features=25, n_failures=5)
    full = solve_mmqe(executions, failures, params=MMQEParams(C=10.0, D=3.0, strategy="full"))
    ws = solve_mmqe(executions, failures, params=MMQEParams(C=10.0, D=3.0))
    assert ws.n_margin_rows_used < ws.n_margin_constraints  # it did work on a subset
    assert ws.objective == pytest.approx(full.objective, rel=1e-7)
    np.testing.assert_allclose(ws.weights_m, full.weights_m, atol=1e-6)


def test_fit_is_bitwise_repeatable():
    executions, failures = random_labels(5, n_executions=10, n_actions=20, n_features=12)
    params = MMQEParams(C=10.0, D=2.0)
    a = fit_mmqe(executions, failures, params=params)
    b = fit_mmqe(executions, failures, params=params)
    assert a.weights_m.tobytes() == b.weights_m.tobytes()


# ---------------------------------------------------------------------------------------------
# Constraints at the solution (constraint_report)


@pytest.mark.parametrize("seed", range(3))
def test_constraints_hold_within_their_slacks(seed):
    executions, failures = random_labels(seed + 20, n_executions=8, n_actions=12, n_features=10, n_failures=3)
    params = MMQEParams(C=2.0, D=1.5)
    sol = solve_mmqe(executions, failures, params=params)
    report = constraint_report(model_of(sol, params), executions, failures, solution=sol)
    assert report["margin_max_violation_minus_slack"] <= 1e-6
    assert report["bellman_max_abs_residual_minus_nu"] <= 1e-6
    assert report["failure_max_violation_minus_slack"] <= 1e-6
    # The slacks the solver chose are the smallest ones (hinges), so objectives agree.
    assert report["objective"] == pytest.approx(sol.objective, rel=1e-6)
    assert report["margin_sum_hinge"] == pytest.approx(sol.xi_s.sum(), abs=1e-5)
    assert report["bellman_sum_abs"] == pytest.approx(np.abs(sol.nu_t).sum(), abs=1e-5)
    json.dumps(report)  # JSON-able for the training report


def test_larger_C_gives_fewer_margin_violations():
    # An expert that follows a hidden linear score with a little noise: nearly separable.
    rng = np.random.default_rng(31)
    w_true = rng.normal(size=8)
    states = []
    for _ in range(30):
        phi_am = rng.normal(size=(10, 8))
        a_star = int(np.argmax(phi_am @ w_true + rng.normal(0.0, 0.3, 10)))
        margin_a = np.full(10, 0.2)
        margin_a[a_star] = 0.0
        states.append(LabelledState(phi_am=phi_am, a_star=a_star, margin_a=margin_a))
    executions = [LabelledExecution(states=(s,)) for s in states]
    sums, counts = [], []
    for C in (0.01, 1.0, 100.0):
        params = MMQEParams(C=C, variant="max_margin")
        report = constraint_report(model_of(solve_mmqe(executions, params=params), params), executions)
        sums.append(report["margin_sum_hinge"])
        counts.append(report["n_states_violated"])
    assert sums[0] > sums[1] > sums[2]
    assert counts[0] >= counts[1] >= counts[2]
    assert counts[0] > counts[2]


def test_large_D_drives_bellman_residuals_to_zero():
    # More features (20) than Bellman equalities: a large D can satisfy all of them.
    executions, failures = random_labels(41, n_executions=4, n_actions=6, n_features=20, n_failures=0)
    residuals = []
    for D in (0.01, 1000.0):
        params = MMQEParams(C=1.0, D=D)
        report = constraint_report(model_of(solve_mmqe(executions, params=params), params), executions)
        residuals.append(report["bellman_sum_abs"])
    assert residuals[0] > 1.0
    assert residuals[1] < 1e-5


def test_report_counts_and_accuracy():
    # Two actions, expert 0 is better under w = (1, 0): accuracy 1, no violations.
    ex = [LabelledExecution(states=(one_state([[2.0, 0.0], [0.0, 0.0]], margin_a=[0.0, 1.0]),))]
    model = QModel(weights_m=np.array([1.0, 0.0]), feature_names=None, params=MMQEParams(D=1.0))
    report = constraint_report(model, ex)
    assert report["expert_top1_accuracy"] == 1.0
    assert report["margin_sum_hinge"] == 0.0
    assert report["bellman_residual_t"] == [2.0 - 9.0]
    assert report["objective"] == pytest.approx(1.0 + 7.0)
    assert "margin_max_violation_minus_slack" not in report  # only with a solution


# ---------------------------------------------------------------------------------------------
# Data validation


def test_nan_margins_are_excluded():
    # The only rival action has a NaN margin: no constraint, so w = 0 in max-margin.
    ex = [LabelledExecution(states=(one_state([[1.0, 0.0], [0.0, 1.0]], margin_a=[0.0, np.nan]),))]
    sol = solve_mmqe(ex, params=MMQEParams(variant="max_margin"))
    assert sol.n_margin_constraints == 0
    np.testing.assert_allclose(sol.weights_m, 0.0, atol=1e-8)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(phi_am=np.ones((3, 2)), a_star=3, margin_a=np.zeros(3)), "out of range"),
        (dict(phi_am=np.ones((3, 2)), a_star=0, margin_a=np.zeros(2)), "shape"),
        (dict(phi_am=np.ones((3, 2)), a_star=0, margin_a=np.array([0.1, 0.0, 0.0])), "margin_a\\[a_star\\]"),
        (dict(phi_am=np.ones((3, 2)), a_star=0, margin_a=np.array([0.0, -1.0, 0.0])), ">= 0"),
        (dict(phi_am=np.full((3, 2), np.nan), a_star=0, margin_a=np.zeros(3)), "NaN"),
        (dict(phi_am=np.ones(3), a_star=0, margin_a=np.zeros(3)), "shape"),
        (dict(phi_am=np.ones((3, 2)), a_star=True, margin_a=np.zeros(3)), "int"),
    ],
)
def test_labelled_state_validation(kwargs, message):
    with pytest.raises(ValueError, match=message):
        LabelledState(**kwargs)


def test_mismatched_feature_counts_and_bad_params_raise():
    ex = [LabelledExecution(states=(one_state(np.ones((2, 3))), one_state(np.ones((2, 4)))))]
    with pytest.raises(ValueError, match="features"):
        solve_mmqe(ex, params=MMQEParams())
    ok = [LabelledExecution(states=(one_state(np.eye(2)),))]
    with pytest.raises(ValueError, match="failure state 0"):
        solve_mmqe(ok, [FailureState(phi_am=np.ones((2, 5)))], params=MMQEParams())
    with pytest.raises(ValueError, match="at least one"):
        solve_mmqe([], params=MMQEParams())
    with pytest.raises(ValueError):
        LabelledExecution(states=())
    with pytest.raises(ValueError):
        MMQEParams(C=0.0)
    with pytest.raises(ValueError):
        MMQEParams(variant="svm")  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------
# The model


def test_save_load_round_trip_is_exact(tmp_path):
    executions, failures = random_labels(51)
    names = [f"f{i}" for i in range(6)]
    model = fit_mmqe(
        executions,
        failures,
        params=MMQEParams(C=7.0, D=0.3, fit_offset=True),
        feature_names=names,
        provenance={"task": "overhand", "label_ids": np.arange(3), "n": np.int64(4), "ok": np.bool_(True)},
    )
    path = tmp_path / "model.json"
    model.save(path)
    loaded = QModel.load(path)
    assert loaded.weights_m.tobytes() == model.weights_m.tobytes()
    assert loaded.offset == model.offset
    assert loaded.params == model.params
    assert loaded.feature_names == tuple(names)
    assert loaded.provenance["task"] == "overhand"
    assert loaded.provenance["label_ids"] == [0, 1, 2]
    assert loaded.provenance["fit"]["status"] == "optimal"
    assert loaded.provenance["fit"]["n_executions"] == len(executions)
    again = QModel.from_dict(json.loads(json.dumps(loaded.to_dict())))
    assert again.to_dict() == loaded.to_dict()
    # Awkward floats survive too.
    odd = QModel(weights_m=np.array([0.1 + 0.2, 1e-300, -np.pi, 2.0**-1074]), feature_names=None, params=MMQEParams())
    assert QModel.from_json(odd.to_json()).weights_m.tobytes() == odd.weights_m.tobytes()


def test_from_dict_rejects_other_formats():
    with pytest.raises(ValueError, match="format"):
        QModel.from_dict({"format": "something", "weights_m": [1.0]})


def test_q_values_and_deterministic_best_action():
    model = QModel(weights_m=np.array([1.0, -1.0]), feature_names=("a", "b"), params=MMQEParams(), offset=0.5)
    phi_am = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 1.0], [0.0, 2.0], [2.0, 0.0]])
    q_a = model.q_values(phi_am)
    assert q_a.shape == (5,)
    np.testing.assert_allclose(q_a, [0.5, 1.5, 2.5, -1.5, 2.5])
    assert model.best_action(phi_am) == 2  # tie between 2 and 4: lowest index
    assert QModel(weights_m=np.zeros(2), feature_names=None, params=MMQEParams()).best_action(phi_am) == 0
    with pytest.raises(ValueError, match="shape"):
        model.q_values(np.ones((3, 3)))
    with pytest.raises(ValueError, match="names"):
        QModel(weights_m=np.zeros(2), feature_names=("a",), params=MMQEParams())


def test_fit_mmqe_provenance_summary():
    executions, failures = random_labels(61)
    model = fit_mmqe(executions, failures, params=MMQEParams(), provenance={"feature_set": "bias+reg"})
    fit = model.provenance["fit"]
    assert model.provenance["feature_set"] == "bias+reg"
    assert fit["n_states"] == sum(len(ex.states) for ex in executions)
    assert fit["n_failures"] == len(failures)
    assert fit["solver"] == "CLARABEL"
    assert fit["solve_time_s"] >= 0.0
    assert fit["objective"] == pytest.approx(
        fit["norm_w_sq"] + 100.0 * fit["sum_xi"] + 1.0 * fit["sum_abs_nu"] + 1.0 * fit["sum_zeta"], rel=1e-6
    )


def test_working_set_round_limit_falls_back_to_full(monkeypatch):
    import core.learning.mmqe as mmqe

    executions, failures = random_labels(8, n_executions=10, n_actions=15, n_features=8, n_failures=2)
    params = MMQEParams(C=10.0, D=1.0)
    expected = solve_mmqe(executions, failures, params=MMQEParams(C=10.0, D=1.0, strategy="full"))
    monkeypatch.setattr(mmqe, "_MAX_ROUNDS", 1)
    sol = solve_mmqe(executions, failures, params=params)
    assert sol.n_rounds == 2
    assert sol.n_margin_rows_used == sol.n_margin_constraints
    np.testing.assert_allclose(sol.weights_m, expected.weights_m, atol=1e-7)
