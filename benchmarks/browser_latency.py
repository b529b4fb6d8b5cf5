"""Labeling latency in the browser: from pressing "start" on the labeling page to the first
candidate playable (simulated, its replay loaded and playing), and to all 10 candidates simulated.
Target on the development machine: <= 2 s and <= 6 s.

    python benchmarks/browser_latency.py                 # a 12-segment library made from the scripted overhand
    python benchmarks/browser_latency.py --library core/data/overhand_library.h5 --runs 3

The server is a real uvicorn process (temporary SQLite file), the browser Debian's headless chromium.
Each run starts a new execution from a library start state. The first run is reported separately
(cold: process pool and registration kernels warming up, nothing prepared). Then each round times
two starts, each after the server has finished preparing the next random start (as it does while
an expert labels the current execution) and is idle again; each execution is skipped once measured:
* on demand: a start with a seed typed in, which is never prepared, so every candidate is simulated
  after pressing "start";
* prepared: a random start, which takes the prepared one (``server.labeling.prepared``).
The browser's CPU time in each run is printed too: headless chromium renders the viser view in
software (SwiftShader) on the cores the simulation workers use, which a labeler's own browser and
GPU would not.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from core.demos.library import DemoLibrary, read_library, segment_name, write_library  # noqa: E402
from tests.e2e.conftest import CHROMIUM, CHROMIUM_ARGS, LiveServer, labeling_env  # noqa: E402


def benchmark_library(path: Path, *, n_demos: int = 3) -> Path:
    """The tiny scripted overhand library (4 segments) repeated ``n_demos`` times with the start
    clouds moved a few millimetres, so that every step has at least 10 distinct candidates."""
    from tests.core.tiny_library import build_tiny_library

    tiny = build_tiny_library(path.with_name("tiny.h5"))
    segments = []
    for demo in range(n_demos):
        for seg in tiny.segments:
            shift = np.array([0.004 * demo, -0.003 * demo, 0.0])
            segments.append(dataclasses.replace(seg, name=segment_name("demo", demo, seg.step), demo=demo,
                                                cloud_n3=(seg.cloud_n3 + shift).astype(seg.cloud_n3.dtype)))
    write_library(DemoLibrary(task="overhand", segments=segments), path)
    return path


def browser_pids() -> list[int]:
    pids = []
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                if b"chromium" in (proc / "cmdline").read_bytes().split(b"\0")[0]:
                    pids.append(int(proc.name))
            except OSError:
                continue  # gone meanwhile
    return pids


def cpu_seconds(pids: list[int]) -> float:
    """utime + stime of these processes (/proc/<pid>/stat fields 14 and 15)."""
    ticks = 0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        ticks += int(fields[11]) + int(fields[12])
    return ticks / os.sysconf("SC_CLK_TCK")


def wait_until_prepared(url: str, timeout_s: float) -> float:
    """Seconds until everything the server prepares ahead is ready (the next random start and the
    next steps, all candidates simulated): the server is idle again."""
    t0 = time.perf_counter()
    while True:
        prepared = httpx.get(f"{url}/api/executions/prepared", timeout=30).json()
        if prepared and all(p["candidates_ready"] >= p["candidates_total"] for p in prepared):
            return time.perf_counter() - t0
        if time.perf_counter() - t0 > timeout_s:
            raise TimeoutError(f"nothing prepared in {timeout_s} s: {prepared}")
        time.sleep(0.2)


def measure(page, url: str, n_candidates: int, timeout_s: float, *,
            seed: int | None) -> tuple[float, float, float, float]:
    page.goto(f"{url}/label")
    page.wait_for_selector("body[data-ready='1']")
    page.select_option("#task", "overhand")
    page.select_option("#start-from", "library_start")
    if seed is not None:
        page.fill("#seed", str(seed))
    page.evaluate("document.activeElement.blur()")
    pids = browser_pids()  # renderer processes come and go with pages: listed on every run
    cpu0 = cpu_seconds(pids)
    t0 = time.perf_counter()
    page.keyboard.press("n")
    # Playable: a simulated candidate is selected and its replay has frames on the timeline.
    page.wait_for_function(
        "() => document.querySelector('#candidates li[aria-selected=true][data-status=done]')"
        " && document.querySelector('#scrub').max > 0",
        timeout=timeout_s * 1000,
    )
    t_first = time.perf_counter() - t0
    page.wait_for_function(
        f"() => Number(document.body.dataset.candidatesDone || 0) >= {n_candidates}", timeout=timeout_s * 1000
    )
    t_all = time.perf_counter() - t0
    browser_cpu = cpu_seconds(pids) - cpu0
    execution = int(page.locator("#execution-id").text_content())
    current = httpx.get(f"{url}/api/executions/{execution}/current", timeout=30).json()
    sims = [c["sim_seconds"] for c in current["candidates"] if c["sim_seconds"] is not None]
    # the labeler moves on (else the server would keep preparing this execution's next step)
    httpx.post(f"{url}/api/executions/{execution}/skip", headers={"X-Knotlab-Labeler": "bench"}, timeout=30)
    return t_first, t_all, statistics.median(sims) if sims else float("nan"), browser_cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--library", type=Path, help="an overhand library (default: built, 12 segments)")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--candidates", type=int, default=10)
    parser.add_argument("--sim-workers", type=int, default=2)
    parser.add_argument("--timeout", type=float, default=120.0)
    args = parser.parse_args()

    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="knotlab-latency-") as tmp_name:
        tmp = Path(tmp_name)
        library = args.library or benchmark_library(tmp / "overhand_bench.h5")
        n_segments = len(read_library(library))
        n_candidates = min(args.candidates, n_segments)
        server = LiveServer(
            f"sqlite:///{tmp / 'latency.db'}",
            tmp / "server.log",
            env={
                **labeling_env(library),
                "KNOTLAB_SIM_WORKERS": str(args.sim_workers),
                "KNOTLAB_AUTO_SIMULATE": str(n_candidates),
            },
        )
        server.start(timeout=180)
        try:
            httpx.post(f"{server.url}/api/labelers", json={"name": "bench"}, timeout=10)
            with sync_playwright() as playwright:
                browser = playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
                context = browser.new_context(viewport={"width": 1400, "height": 900})
                context.add_init_script("localStorage.setItem('knotlab.labeler', 'bench');")
                page = context.new_page()
                cold = measure(page, server.url, n_candidates, args.timeout, seed=None)
                on_demand, prepared, preparing = [], [], []
                for i in range(args.runs):
                    preparing.append(wait_until_prepared(server.url, args.timeout))
                    on_demand.append(measure(page, server.url, n_candidates, args.timeout, seed=i + 1))
                    wait_until_prepared(server.url, args.timeout)
                    prepared.append(measure(page, server.url, n_candidates, args.timeout, seed=None))
                browser.close()
        finally:
            server.stop()
    print(f"library: {library.name if args.library else 'scripted overhand x3'} ({n_segments} segments), "
          f"{args.sim_workers} simulation workers, {n_candidates} candidates simulated per step")
    runs = [("cold", cold)] + [(f"{kind} {i + 1}", r) for i in range(args.runs)
                               for kind, r in (("on demand", on_demand[i]), ("prepared", prepared[i]))]
    for name, (first, every, sim, browser_cpu) in runs:
        print(f"{name}: first candidate playable {first:.2f} s, all {n_candidates} simulated {every:.2f} s "
              f"(median simulation {sim:.2f} s per candidate; browser CPU {browser_cpu:.1f} s)")
    print(f"preparing the next start took {statistics.median(preparing):.1f} s (median) in the background "
          "after the previous random start")
    for kind, results in (("on demand", on_demand), ("prepared", prepared)):
        print(f"{kind} median: first playable {statistics.median(r[0] for r in results):.2f} s (target <= 2 s), "
              f"all {n_candidates} {statistics.median(r[1] for r in results):.2f} s (target <= 6 s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
