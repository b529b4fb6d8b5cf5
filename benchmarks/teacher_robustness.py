"""Does the scripted teacher still tie its knot when its start moves by a fraction of a millimetre?

    python benchmarks/teacher_robustness.py --task figure_eight --demos 5 --copies 10 --sigma-mm 0.2 [--workers 2]
        [--library FILE] [--seed S] [--only demo3,demo4]

Starts: the straight rope with the nominal parameters, then the first ``--demos`` shipped
demonstrations' starts (``demo{d}-seg00``) with the parameters recorded for them in the library (the
task's shipped one unless ``--library``); every run with the library's grip and its generator's
teacher (``DemoLibrary.gripper``, ``KnotScript.for_generator``).
Copy c of start s adds Gaussian noise of ``--sigma-mm`` to every node (``np.random.default_rng([seed,
s, c])``, rebuilt through ``state_from_nodes``: ``core.teacher.robustness``) and runs the whole script
from it (a library built with ``--robust-copies`` drew its own copies with other keys). Issue 17 asks
for at least 9 of 10 copies tied from every start. Prints per start the copies tied and where the
others stopped, then the total with a 95% Wilson interval.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# task, library, start index, start name, copy, sigma (m), seed, grip force (N; 0: the library's)
Job = tuple[str, str, int, str, int, float, int, float]


def _as_params(script: Any, recorded: dict[str, Any] | None) -> Any:
    """The script's parameter dataclass from its recorded dict (lists back to tuples); nominal if None."""
    if recorded is None:
        return script.default_params()

    def tup(v: Any) -> Any:
        return tuple(tup(x) for x in v) if isinstance(v, list) else v

    fields = {f.name for f in dataclasses.fields(script.default_params())}
    return type(script.default_params())(**{k: tup(v) for k, v in recorded.items() if k in fields})


def run_copy(job: Job) -> Any:
    """The teacher's ``ScriptRun`` from copy ``c`` of start ``name`` (key ``(seed, s)``)."""
    from core.benchmark.tasks import TASKS, straight_state
    from core.datasets import data_path
    from core.demos.library import read_library
    from core.sim.state import RopeState
    from core.sim.world import RopeWorld
    from core.teacher import get_script
    from core.teacher.robustness import run_from_copy

    task, library_path, s, name, c, sigma, seed, grip_force = job
    script = get_script(task)
    rope = script.rope
    library = read_library(library_path or data_path(TASKS[task].library_file))
    if name == "straight":
        start, params = straight_state(rope), _as_params(script, None)
    else:
        seg = library.segments[library.index(f"{name}-seg00")]
        start = RopeState.from_array(seg.rope_state_l13, link_length=rope.link_length)
        params = _as_params(script, library.generator["params"][name])
    # the recipe and the grip as the library's generator ran them
    params = script.for_generator(params, int(library.generator["version"]))
    gripper = library.gripper if not grip_force else dataclasses.replace(library.gripper, max_force=grip_force)
    with RopeWorld(rope, gripper=gripper) as world:
        return run_from_copy(script, params, start, world, key=(seed, s), copy=c, sigma=sigma)


def _one(job: Job) -> tuple[int, str, bool, str | None, float]:
    t0 = time.perf_counter()
    run = run_copy(job)
    return job[2], job[3], run.success, run.error, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="figure_eight")
    ap.add_argument("--demos", type=int, default=5, help="shipped demonstration starts after the straight rope")
    ap.add_argument("--copies", type=int, default=10)
    ap.add_argument("--sigma-mm", type=float, default=0.2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--library", default="", help="library HDF5 (default: the task's shipped one)")
    ap.add_argument("--no-straight", action="store_true", help="only the shipped demonstrations' starts")
    ap.add_argument("--grip-force", type=float, default=0.0,
                    help="what-if: the library's grip with this max_force (N) instead of its own")
    ap.add_argument("--only", default="", help="comma-separated start names (e.g. demo5,demo10): run just these, "
                                               "with the copies they get in the full run")
    args = ap.parse_args()
    from tqdm import tqdm

    from core.benchmark.stats import wilson_interval
    from core.parallel.executor import make_executor

    names = ([] if args.no_straight else ["straight"]) + [f"demo{d}" for d in range(args.demos)]
    only = [n for n in args.only.split(",") if n]
    if unknown := sorted(set(only) - set(names)):
        ap.error(f"--only: {', '.join(unknown)} not among the starts ({names[0]} .. {names[-1]})")
    if args.grip_force < 0:
        ap.error(f"--grip-force must be positive (0: the library's), got {args.grip_force}")
    jobs: list[Job] = [(args.task, args.library, s, name, c, args.sigma_mm / 1000.0, args.seed, args.grip_force)
                       for s, name in enumerate(names) if not only or name in only for c in range(args.copies)]
    t0 = time.perf_counter()
    with make_executor(kind="local", workers=args.workers) as executor:
        results = sorted((r for _, r in tqdm(executor.map(_one, jobs), total=len(jobs), desc="teacher runs")),
                         key=lambda r: r[0])
    wall = time.perf_counter() - t0
    grip = f", grip force {args.grip_force} N (what-if)" if args.grip_force else ""
    print(f"task {args.task}: {args.copies} copies per start, sigma {args.sigma_mm} mm, seed {args.seed}{grip}")
    for s, name in enumerate(names):
        mine = [r for r in results if r[0] == s]
        if not mine:
            continue
        stops = collections.Counter(r[3] for r in mine if r[3])
        print(f"  {name:9s} tied {sum(r[2] for r in mine)}/{len(mine)}  "
              + ", ".join(f"{k} x {why}" for why, k in stops.most_common()))
    ok = sum(r[2] for r in results)
    lo, hi = wilson_interval(ok, len(results))
    print(f"all: {ok}/{len(results)} = {ok / len(results):.0%} (95% Wilson {lo:.0%}-{hi:.0%}); "
          f"{wall:.0f} s wall, {sum(r[4] for r in results) / len(results):.1f} s per run")


if __name__ == "__main__":
    main()
