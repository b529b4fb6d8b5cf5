"""Where the scripted teacher's runs from perturbed copies fail: per copy and step, the links each
gripper closed on and the links that slipped out.

    python benchmarks/teacher_grasps.py --task figure_eight --start demo10 --copies 10 [--seed 0] [--library FILE]
        [--workers 2]

The copies are ``benchmarks/teacher_robustness.py``'s (same ``--seed``, same start index), so its
failures can be looked at here one by one. A clean grasp holds 2 links; a grasp of a curled end or an
end lying across another strand holds 4-5, each with a share of the grip, and those tend to slip.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from teacher_robustness import Job  # noqa: E402


def _one(job: Job) -> tuple[int, bool, str | None, list[tuple[int, str, str]]]:
    from teacher_robustness import run_copy

    run = run_copy(job)
    steps = []
    for rec in run.records:
        ex = rec.outcome.execution
        held = " ".join(f"{g.gripper}:{len(g.capsules)}" for g in ex.grasps) if ex else ""
        slipped = " ".join(f"{sl.gripper}:{sl.capsule}" for sl in ex.slips) if ex else ""
        steps.append((rec.step, held, slipped))
    return job[4], run.success, run.error, steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="figure_eight")
    ap.add_argument("--start", required=True, help="straight or demo<k> (the library's demonstration k)")
    ap.add_argument("--copies", type=int, default=10)
    ap.add_argument("--sigma-mm", type=float, default=0.2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--library", default="", help="library HDF5 (default: the task's shipped one)")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    if args.start != "straight" and not (args.start.startswith("demo") and args.start[4:].isdigit()):
        ap.error(f"--start must be straight or demo<k>, got {args.start!r}")
    s = 0 if args.start == "straight" else int(args.start[4:]) + 1  # teacher_robustness's start index
    from core.parallel.executor import make_executor

    jobs: list[Job] = [(args.task, args.library, s, args.start, c, args.sigma_mm / 1000.0, args.seed, 0.0)
                       for c in range(args.copies)]
    with make_executor(kind="local", workers=args.workers) as executor:
        results = sorted(r for _, r in executor.map(_one, jobs))
    print(f"task {args.task}, start {args.start}, seed {args.seed}: links held per grasp (gripper:count), "
          "links slipped out")
    for c, ok, error, steps in results:
        print(f"  copy {c}: {'tied' if ok else error}")
        for step, held, slipped in steps:
            print(f"      step {step}: held {held}" + (f"; slipped {slipped}" if slipped else ""))


if __name__ == "__main__":
    main()
