"""Speed and quality figures of the rope world (core.sim). Prints a table; not a timed test.

    python benchmarks/sim_speed.py            # default parameters, 50- and 70-link ropes
    python benchmarks/sim_speed.py --quick    # shorter runs

Figures (CPU time of this process, so that other load on the machine disturbs them less; the wall
time is printed too):
* steps/s of ``stepSimulation`` for a rope at rest and while one gripper drags it by an end across
  the table (grasp, drag 0.25 m in a curve at 0.15 m/s, 2 cm above the table), and per simulated
  second of execution including our per-frame work (pose reads, diagnostics, plastic re-anchoring);
* joint gap and penetration seen while dragging;
* rebuild (``reset``) cost, ``settle`` steps after a drop, observation cost;
* wall time of one pick-and-place move (execute + settle) of the overhand rope.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.demos.trajectory import GRIPPER_CLOSED, GRIPPER_OPEN, BimanualTrajectory  # noqa: E402
from core.sim.motions import MotionLimits, MotionPlan, park, pick_and_place, top_down  # noqa: E402
from core.sim.params import OVERHAND_ROPE, RopeParams, SimParams  # noqa: E402
from core.sim.result import ExecutionResult  # noqa: E402
from core.sim.world import RopeWorld  # noqa: E402


def drag_trajectory(nodes: np.ndarray, *, seconds: float) -> BimanualTrajectory:
    """Right gripper grasps near the right end, drags it along an arc 2 cm above the table, releases."""
    end = nodes[-3]
    plan = MotionPlan(park("l"), top_down(end + [0, 0, 0.03]), MotionLimits(speed=0.15))
    plan.move("r", [top_down(end), top_down(end, 0.0, GRIPPER_CLOSED, dwell=3)])
    n_arc = 12
    angles = np.linspace(0.0, 0.5 * seconds, n_arc)  # keeps dragging for ~seconds
    centre = end + [-0.25, 0.0, 0.0]
    wps = [top_down(centre + 0.25 * np.array([np.cos(a), np.sin(a), 0.0]) + [0, 0, 0.02], a, GRIPPER_CLOSED)
           for a in angles]
    plan.move("r", wps, limits=MotionLimits(speed=0.15, profile="linear"))
    plan.move("r", [top_down(wps[-1].position, angles[-1], GRIPPER_OPEN)])
    return plan.trajectory()


def bench_rope(n_links: int, sim: SimParams, *, quick: bool) -> None:
    rope = RopeParams(n_links=n_links)
    repeats = 2 if quick else 3
    with RopeWorld(rope, sim=sim) as w:
        start = w.state()
        rebuild = float("inf")
        for _ in range(5):
            t0 = time.perf_counter()
            w.reset(start)
            rebuild = min(rebuild, time.perf_counter() - t0)
        n_rest = 240 if quick else 720
        rest_cpu = float("inf")
        for _ in range(repeats):
            w.reset(start)
            c0 = time.process_time()
            w.step(n_rest)
            rest_cpu = min(rest_cpu, time.process_time() - c0)
        w.reset(start)
        traj = drag_trajectory(w.nodes(), seconds=2.0 if quick else 5.0)
        res, total_cpu, step_cpu = timed_execute(w, traj, repeats=repeats)
        d = res.diagnostics
        print(f"{n_links:3d} links | rest {n_rest / rest_cpu:5.0f} steps/s | dragged: stepSimulation "
              f"{res.n_steps / step_cpu:5.0f} steps/s, whole execute {res.n_steps / total_cpu:5.0f} steps/s "
              f"= {res.n_steps * sim.dt / total_cpu:4.2f} simulated s per CPU s | "
              f"gap {d.max_joint_gap * 1000:4.2f} mm, "
              f"penetration {d.max_penetration * 1000:4.2f} mm | rebuild {rebuild * 1000:5.1f} ms")


def timed_execute(w: RopeWorld, traj: BimanualTrajectory, *, repeats: int) -> tuple[ExecutionResult, float, float]:
    """Execute ``repeats`` times (each from the same state, so identically); return the result and
    the smallest CPU seconds of the whole execution and of the time inside ``stepSimulation`` alone
    (the minimum over repeats filters out the other load on the machine)."""
    import pybullet as p

    spent = 0.0
    original = p.stepSimulation

    def timed(*args: object, **kwargs: object) -> object:
        nonlocal spent
        c0 = time.process_time()
        out = original(*args, **kwargs)
        spent += time.process_time() - c0
        return out

    start = w.state()
    best_total, best_steps = float("inf"), float("inf")
    p.stepSimulation = timed  # type: ignore[assignment]
    try:
        for _ in range(repeats):
            w.reset(start)
            spent = 0.0
            c0 = time.process_time()
            res = w.execute(traj, record_every=10)
            best_total = min(best_total, time.process_time() - c0)
            best_steps = min(best_steps, spent)
    finally:
        p.stepSimulation = original  # type: ignore[assignment]
    return res, best_total, best_steps


def bench_pick_and_place(sim: SimParams) -> None:
    with RopeWorld(OVERHAND_ROPE, sim=sim) as w:
        w.settle()
        nodes = w.nodes()
        plan = MotionPlan(park("l"), top_down(nodes[60] + [0, 0, 0.05]))
        plan.move("r", pick_and_place(nodes[60], nodes[60] + [-0.2, 0.2, 0.0], pick_yaw=0.0, place_yaw=0.8))
        traj = plan.trajectory()
        t0 = time.perf_counter()
        res = w.execute(traj, record_every=4)
        t_exec = time.perf_counter() - t0
        t0 = time.perf_counter()
        n_settle = w.settle()
        t_settle = time.perf_counter() - t0
        t0 = time.perf_counter()
        for k in range(20):
            w.observe(noise_std=0.001, seed=k)
        t_obs = (time.perf_counter() - t0) / 20
        d = res.diagnostics
        print(f"pick-and-place (70 links): {len(traj)} frames = {traj.duration:.1f} s simulated, {res.n_steps} steps; "
              f"wall {t_exec:.2f} s execute + {t_settle:.3f} s settle ({n_settle} steps); "
              f"gap {d.max_joint_gap * 1000:.2f} mm, penetration {d.max_penetration * 1000:.2f} mm, "
              f"misgrasp {res.misgrasp}; observe {t_obs * 1000:.2f} ms")


def bench_settle(sim: SimParams) -> None:
    """Settle steps after dropping the rope 5 cm, and after a fresh build on the table."""
    with RopeWorld(OVERHAND_ROPE, sim=sim) as w:
        fresh = w.settle()
        st = w.state()
        from core.sim.state import RopeState

        lifted = RopeState.at_rest(st.position_l3 + [0, 0, 0.05], st.quaternion_l4, link_length=st.link_length)
        w.reset(lifted)
        dropped = w.settle()
        print(f"settle: fresh straight rope {fresh} steps, dropped from 5 cm {dropped} steps "
              f"(tolerance {sim.settle_tolerance * 1000:.0f} mm over {sim.settle_window} steps, "
              f"cap {sim.settle_max_steps})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--sim", default="", help="SimParams overrides, e.g. 'solver_iterations=8,cone_friction=False'")
    args = ap.parse_args()
    sim = SimParams(**eval(f"dict({args.sim})"))  # noqa: S307 - a developer's command line
    print(f"dt 1/{1 / sim.dt:.0f}, solver {sim.solver_iterations}x{sim.joint_inner_iterations} "
          f"(contact mode {sim.contact_solver_iterations}x{sim.contact_joint_inner_iterations}), "
          f"bend {OVERHAND_ROPE.bend_model} {OVERHAND_ROPE.bend_max_force} N*m")
    for n in (50, 70):
        bench_rope(n, sim, quick=args.quick)
    bench_pick_and_place(sim)
    bench_settle(sim)


if __name__ == "__main__":
    main()
