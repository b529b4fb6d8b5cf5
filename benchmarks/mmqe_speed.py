"""Solve time of the MMQE QP at the paper's scale, on synthetic labels (not a test).

Default size: 130 labelled executions of 3-6 steps (4.5 on average, ~585 states), 148 actions,
50 failure states, and the docs/design.md §7 feature layout: action bias one-hot (148) + shared
registration cost (1) + end-effector distance (1) + 70 landmarks (identical across a state's
actions) = 220 features; ``--per-action-reg`` adds the per-action registration component
(M = 368); ``--dense`` replaces all features by dense random numbers (the worst case for sparsity).

    python benchmarks/mmqe_speed.py                       # working set vs full, Clarabel
    python benchmarks/mmqe_speed.py --strategies working_set --variants mmqe max_margin
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.learning.mmqe import FailureState, LabelledExecution, LabelledState, MMQEParams, solve_mmqe
from core.learning.qmodel import QModel, constraint_report


def synthetic_labels(
    *,
    n_executions: int,
    n_actions: int,
    n_landmarks: int,
    n_failures: int,
    per_action_reg: bool,
    dense: bool,
    seed: int,
) -> tuple[list[LabelledExecution], list[FailureState]]:
    """Labels whose expert prefers low registration cost, small end-effector distance and some
    actions over others (a hidden per-action bias), with noise; margins in metres."""
    rng = np.random.default_rng(seed)
    bias_true_a = rng.normal(0.0, 1.0, n_actions)
    n_features = n_actions + 2 + n_landmarks + (n_actions + 1 - 1 if per_action_reg else 0)

    def features(n_a: int) -> np.ndarray:
        if dense:
            return rng.normal(0.0, 1.0, (n_a, n_features))
        reg_a = rng.lognormal(0.0, 0.5, n_a)
        ee_a = np.where(rng.random(n_a) < 0.3, 0.0, rng.exponential(0.02, n_a))
        land = rng.random(n_landmarks) ** 4
        land /= land.sum()
        parts = [np.eye(n_a), reg_a[:, None], ee_a[:, None], np.repeat(land[None], n_a, axis=0)]
        if per_action_reg:
            parts.append(np.eye(n_a) * reg_a[:, None])
        return np.hstack(parts)

    executions = []
    for _ in range(n_executions):
        n_steps = int(rng.choice([3, 4, 5, 6]))
        states = []
        for _ in range(n_steps):
            phi_am = features(n_actions)
            score_a = bias_true_a - 2.0 * phi_am[:, n_actions] - 20.0 * phi_am[:, n_actions + 1]
            score_a = score_a + rng.normal(0.0, 0.5, n_actions)
            a_star = int(np.argmax(score_a))
            margin_a = np.clip(0.05 * (score_a[a_star] - score_a), 0.0, 0.3)
            margin_a[rng.random(n_actions) < 0.02] = np.nan
            margin_a[a_star] = 0.0
            states.append(LabelledState(phi_am=phi_am, a_star=a_star, margin_a=margin_a))
        executions.append(LabelledExecution(states=tuple(states)))
    failures = [FailureState(phi_am=features(n_actions)) for _ in range(n_failures)]
    return executions, failures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--executions", type=int, default=130)
    parser.add_argument("--actions", type=int, default=148)
    parser.add_argument("--landmarks", type=int, default=70)
    parser.add_argument("--failures", type=int, default=50)
    parser.add_argument("--per-action-reg", action="store_true")
    parser.add_argument("--dense", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--C", type=float, default=100.0)
    parser.add_argument("--D", type=float, default=1.0)
    parser.add_argument("--solver", default="CLARABEL", choices=["CLARABEL", "OSQP", "SCS"])
    parser.add_argument("--strategies", nargs="+", default=["working_set", "full"], choices=["working_set", "full"])
    parser.add_argument("--variants", nargs="+", default=["mmqe"], choices=["mmqe", "max_margin"])
    args = parser.parse_args()

    t0 = time.perf_counter()
    executions, failures = synthetic_labels(
        n_executions=args.executions,
        n_actions=args.actions,
        n_landmarks=args.landmarks,
        n_failures=args.failures,
        per_action_reg=args.per_action_reg,
        dense=args.dense,
        seed=args.seed,
    )
    n_states = sum(len(ex.states) for ex in executions)
    n_features = executions[0].states[0].n_features
    print(
        f"labels: {len(executions)} executions, {n_states} states, {args.actions} actions, "
        f"{n_features} features, {len(failures)} failures ({'dense' if args.dense else 'structured'}); "
        f"generated in {time.perf_counter() - t0:.1f} s"
    )
    reference: dict[str, np.ndarray] = {}
    for variant in args.variants:
        for strategy in args.strategies:
            params = MMQEParams(C=args.C, D=args.D, variant=variant, solver=args.solver, strategy=strategy)  # type: ignore[arg-type]
            cpu0 = time.process_time()
            sol = solve_mmqe(executions, failures, params=params)
            cpu = time.process_time() - cpu0
            model = QModel(weights_m=sol.weights_m, feature_names=None, params=params, offset=sol.offset)
            rep = constraint_report(model, executions, failures, solution=sol)
            diff = ""
            if variant in reference:
                diff = f"  max|w - w_first| = {np.abs(sol.weights_m - reference[variant]).max():.2e}"
            else:
                reference[variant] = sol.weights_m
            print(
                f"{variant:10s} {strategy:11s} {sol.status:8s} wall {sol.wall_time_s:6.2f} s, cpu {cpu:6.2f} s "
                f"(solver {sol.solve_time_s:6.2f} s, {sol.n_rounds} rounds, "
                f"{sol.n_margin_rows_used}/{sol.n_margin_constraints} margin rows, "
                f"{sol.n_failure_rows_used}/{sol.n_failure_constraints} failure rows)  "
                f"objective {sol.objective:.6f}, recomputed {rep['objective']:.6f}, "
                f"max viol-slack {rep['margin_max_violation_minus_slack']:.1e}, "
                f"top1 {rep['expert_top1_accuracy']:.3f}{diff}",
                flush=True,
            )


if __name__ == "__main__":
    main()
