"""Cost and grip behaviour of the pull test (``core.sim.pull``) on tied demonstration knots.

    python benchmarks/pull_test_cost.py [--task overhand] [--n 8] [--speed V]

The final states of the first ``n`` demonstrations of the shipped library (the last segment
executed from its recorded start state, as ``core.benchmark.mdp.Transition`` would) are pulled:

1. with the task's ``PullParams``, timed (CPU and wall seconds per pull: execution, settling and
   both classifications);
2. again with a pass-through monitor at every physics step (``core.sim.passthrough``), with the
   task's pull grip and with the robot's own grip (``GripperParams.max_force``): how far the ends
   were pulled, how often the grip slipped, over/under flips of touching strands, the largest
   capsule overlap -- beside the largest overlap of the tying executions themselves.

One process, one simulation at a time.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="overhand")
    ap.add_argument("--n", type=int, default=8)
    ap.add_argument("--speed", type=float, default=None, help="override the task pull's speed (m/s)")
    args = ap.parse_args()
    import dataclasses

    import numpy as np

    from core.benchmark.mdp import MDPParams
    from core.benchmark.tasks import get_task
    from core.datasets import data_path
    from core.demos.library import read_library
    from core.sim.params import DEFAULT_GRIPPER
    from core.sim.passthrough import PassThroughMonitor
    from core.sim.pull import pull_test
    from core.sim.state import RopeState
    from core.sim.world import RopeWorld
    from core.teacher.base import execute

    spec = get_task(args.task)
    if args.speed is not None:
        spec = dataclasses.replace(spec, pull=dataclasses.replace(spec.pull, speed=args.speed))
    robot = DEFAULT_GRIPPER  # what every task's transitions grasp with (RopeWorld's default)
    lib = read_library(data_path(spec.library_file))
    last = max(s.step for s in lib)
    segments = [s for s in lib if s.kind == "demo" and s.step == last][: args.n]
    mdp = MDPParams(rope=spec.rope, pull=None)
    link = spec.rope.link_length
    contact = 2 * spec.rope.radius + spec.pull.contact_margin
    grips = {f"pull grip {spec.pull.grip_force:g} N": spec.pull,
             f"robot grip {robot.max_force:g} N": dataclasses.replace(spec.pull, grip_force=robot.max_force)}
    rows: dict[str, list[tuple[float, bool, int, float, bool]]] = {k: [] for k in grips}
    cpu, wall, tying_overlap = [], [], []
    with RopeWorld(spec.rope) as world:
        for seg in segments:
            out = execute(world, RopeState.from_array(seg.rope_state_l13, link_length=link), seg.trajectory,
                          params=mdp)
            assert out.execution is not None
            tying_overlap.append(out.execution.diagnostics.max_penetration)
            if out.failure is not None or out.knot != spec.goal:
                print(f"{seg.name}: replay gave {out.knot} ({out.failure}), skipped")
                continue
            c0, t0 = time.process_time(), time.perf_counter()
            verdict = pull_test(world, out.next_state, goal=spec.goal, params=spec.pull)
            cpu.append(time.process_time() - c0)
            wall.append(time.perf_counter() - t0)
            line = [f"{seg.name}: {cpu[-1]:.2f} s CPU"]
            for name, params in grips.items():
                monitor = PassThroughMonitor(link_length=link, contact_distance=contact, last_n3=out.next_state.nodes())
                v = pull_test(world, out.next_state, goal=spec.goal, params=params, on_step=monitor)
                rows[name].append((v.pulled_distance, v.slipped, len(monitor.flips), v.max_penetration, v.passed))
                line.append(f"{name}: pulled {100 * v.pulled_distance:.0f} cm{' (slipped)' if v.slipped else ''}, "
                            f"{v.knot_over}/{v.knot_under}, overlap {1e3 * v.max_penetration:.1f} mm, "
                            f"{len(monitor.flips)} flips")
            assert verdict.passed == rows[next(iter(grips))][-1][4]  # the monitor does not change the verdict
            print("; ".join(line), flush=True)
    n = len(cpu)
    print(f"\n{args.task}: {n} tied demonstration knots, pull {spec.pull}")
    print(f"pull test cost: {np.mean(cpu):.2f} s CPU per pull (max {np.max(cpu):.2f}), "
          f"{np.mean(wall):.2f} s wall (max {np.max(wall):.2f})")
    for name, r in rows.items():
        d = np.array([x[0] for x in r])
        print(f"{name}: passed {sum(x[4] for x in r)}/{n}, slipped {sum(x[1] for x in r)}/{n}, pulled "
              f"{100 * d.min():.0f}-{100 * d.max():.0f} cm (mean {100 * d.mean():.1f}) of "
              f"{100 * spec.pull.distance:.0f}, "
              f"flips at physics-step resolution {sum(x[2] for x in r)}, largest overlap "
              f"{1e3 * max(x[3] for x in r):.1f} mm")
    print(f"tying executions themselves: largest overlap {1e3 * max(tying_overlap):.1f} mm")


if __name__ == "__main__":
    main()
