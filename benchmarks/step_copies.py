"""Perturbed copies of a later step's starts: how many are still a start of that step, and how their
transfers fare with different grip forces.

    python benchmarks/step_copies.py --task figure_eight --step 2 --copies 4 --forces 0.6,1.5

For every library segment of ``--step`` and copy c (generator ``np.random.default_rng([0, a, c])``, as
``knotlab library replay-rates`` drew them before copies had to keep the step before), the start is
perturbed by the benchmark protocol keeping only its crossing count. Prints how many copies still pass
the teacher's check of the step before (the rest are no start of this step), then, on those, how often
the segment's transfer does its step with each grip force (``GripperParams.max_force``, N).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    from core.benchmark.evaluate import EpisodeConfig
    from core.benchmark.mdp import Transition
    from core.benchmark.tasks import TASKS
    from core.datasets import data_path
    from core.demos.library import read_library
    from core.learning.replay_rates import replay_start
    from core.sim.params import GripperParams
    from core.teacher import get_script

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="figure_eight", choices=sorted(TASKS))
    parser.add_argument("--step", type=int, default=2)
    parser.add_argument("--copies", type=int, default=4)
    parser.add_argument("--forces", default="0.6,1.5", help="grip forces in N, comma-separated")
    args = parser.parse_args()
    script = get_script(args.task)
    if not 0 < args.step < script.n_steps:
        sys.exit(f"--step {args.step}: give a step after the first, below {script.n_steps}")
    forces = [float(f) for f in args.forces.split(",")]
    library_path = str(data_path(TASKS[args.task].library_file))
    library = read_library(library_path)
    drawn = kept = 0
    did = dict.fromkeys(forces, 0)
    with Transition(EpisodeConfig.for_task(args.task).mdp) as transition:
        world = transition.world()
        for a, seg in enumerate(library.segments):
            if seg.step != args.step:
                continue
            for c in range(args.copies):
                state = replay_start((args.task, library_path, a, c, 0), transition, keep_step_before=False)
                if state is None:
                    continue
                drawn += 1
                if not script.check(args.step - 1, state.nodes()):
                    continue
                kept += 1
                outcomes = []
                for force in forces:
                    world.gripper = GripperParams(max_force=force)
                    out = transition(state, seg)
                    ok = out.failure is None and script.check(args.step, out.next_state.nodes())
                    did[force] += ok
                    outcomes.append(f"{force} N: {'did it' if ok else out.failure or out.knot}")
                print(f"{seg.name} copy {c}: " + ", ".join(outcomes), flush=True)
    print(f"{args.task} step {args.step}: {kept} of {drawn} copies that keep the crossing count pass the check of "
          f"step {args.step - 1}")
    for force in forces:
        print(f"  grip {force} N: {did[force]} of {kept} transfers do step {args.step}")


if __name__ == "__main__":
    main()
