"""Registration speed: one scene cloud against a demo library, batch registrar vs a one-pair loop.

    python benchmarks/registration_speed.py [--demos 148] [--points 150] [--repeats 10] [--setting cheap]

Prints fits per second for ``BatchRegistrar.costs`` (library factorised once, the scene once per call,
all demos in one compiled parallel call) and for a plain loop of ``register(demo, scene)`` calls (each
factorises both clouds), their ratio, and the largest cost difference between the two paths.
Anchors: the original GPU batch did 2,042 cheap fits/s on a GTX 770; rapprentice's per-pair numpy
TPS-RPM runs 134 fits/s (60 points) and 23 fits/s (150 points) on one core of this machine.
The machine is shared: figures are best and median over repeats, with the load average at the start.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.registration.registrar import CHEAP, EXACT, BatchRegistrar, register  # noqa: E402


def rope_cloud(rng: np.random.Generator, n_points: int, length: float = 1.4) -> np.ndarray:
    """Points along a random smooth planar curve of ``length`` m on the table, with 1 mm noise."""
    t = np.linspace(0.0, 1.0, 400)
    angle = sum(rng.normal(0.0, 1.5 / k) * np.sin(np.pi * k * t + rng.uniform(0, 2 * np.pi)) for k in (1, 2, 3))
    xy = np.cumsum(np.c_[np.cos(angle), np.sin(angle)], axis=0)
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]
    s = np.linspace(0.0, arc[-1], n_points)
    pts = np.c_[np.interp(s, arc, xy[:, 0]), np.interp(s, arc, xy[:, 1])] * (length / arc[-1])
    pts += rng.uniform(-0.2, 0.2, 2) - pts.mean(axis=0)
    cloud = np.c_[pts, np.full(n_points, 0.006)]
    return cloud + rng.normal(0.0, 0.001, cloud.shape)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--demos", type=int, default=148)
    parser.add_argument("--points", type=int, default=150)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--loop-pairs", type=int, default=148, help="pairs timed in the one-pair loop")
    parser.add_argument("--setting", choices=["cheap", "exact"], default="cheap")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    params = CHEAP if args.setting == "cheap" else EXACT
    rng = np.random.default_rng(args.seed)
    library = [rope_cloud(rng, args.points) for _ in range(args.demos)]
    scene = rope_cloud(rng, args.points)
    print(f"library: {args.demos} clouds x {args.points} points; setting {args.setting} "
          f"({params.n_iter} iterations); load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cpus")

    t0 = time.perf_counter()
    registrar = BatchRegistrar(library, params=params)
    print(f"BatchRegistrar construction (per-demo factorisation): {time.perf_counter() - t0:.2f} s")
    t0 = time.perf_counter()
    batch_costs = registrar.costs(scene)  # first call loads (or compiles) the kernel
    print(f"first costs() call (kernel load/compile): {time.perf_counter() - t0:.2f} s")

    wall, cpu = [], []
    for _ in range(args.repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        batch_costs = registrar.costs(scene)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    best, median = min(wall), float(np.median(wall))
    batch_rate = args.demos / best
    print(f"batch:  {args.demos / best:8.0f} fits/s best, {args.demos / median:8.0f} median "
          f"({best * 1e3:.1f} / {median * 1e3:.1f} ms per library; CPU {np.median(cpu) / median:.2f} cores busy)")
    per_cpu_second = args.demos / min(cpu)
    print(f"batch:  {per_cpu_second:8.0f} fits per CPU-second (load-independent; x{os.cpu_count()} on idle cores "
          f"= {per_cpu_second * (os.cpu_count() or 1):.0f} fits/s)")

    pairs = min(args.loop_pairs, args.demos)
    register(library[0], scene, params=params)
    t0 = time.perf_counter()
    loop_costs = np.array([register(library[k], scene, params=params).cost for k in range(pairs)])
    loop_time = time.perf_counter() - t0
    loop_rate = pairs / loop_time
    print(f"loop:   {loop_rate:8.0f} fits/s (register() per pair, {pairs} pairs, {loop_time:.2f} s)")
    print(f"ratio batch/loop: {batch_rate / loop_rate:.1f}x (anchor: GPU batch 2,042 fits/s)")
    diff = np.abs(batch_costs[:pairs] - loop_costs)
    print(f"max |cost batch - cost loop|: {diff.max():.3g} (relative {np.max(diff / np.abs(loop_costs)):.3g}); "
          f"costs range {batch_costs.min():.3g} .. {batch_costs.max():.3g}")


if __name__ == "__main__":
    main()
