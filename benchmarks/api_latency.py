"""Labeling latency: start an execution -> first candidate simulated -> all top-N simulated.

    python benchmarks/api_latency.py LIBRARY.h5 [--count 10] [--workers 2] [--mode perturbed]

Runs the real app (TestClient, temporary SQLite file, the simulation pool of ``--workers``
processes, started cold) and prints the wall times measured through the API. Its starts name a
seed, so none is prepared ahead (``server.labeling.prepared``): every candidate is simulated on demand.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
warnings.filterwarnings("ignore")


def main() -> None:
    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.settings import Settings

    parser = argparse.ArgumentParser()
    parser.add_argument("library")
    parser.add_argument("--task", default="overhand")
    parser.add_argument("--count", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--mode", default="perturbed", choices=["perturbed", "library_start"])
    parser.add_argument("--runs", type=int, default=2, help="executions in a row (the first one is cold)")
    parser.add_argument("--pause", type=float, default=5.0,
                        help="seconds between executions (a simulation the server started ahead may finish)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(database_url=f"sqlite:///{tmp}/bench.db", library_paths=((args.task, args.library),),
                            auto_simulate=args.count, sim_workers=args.workers, viser_enabled=False,
                            start_worker=False)
        t_app = time.perf_counter()
        with TestClient(create_app(settings), client=("127.0.0.1", 5000)) as client:
            print(f"app start: {time.perf_counter() - t_app:.2f} s")
            client.post("/api/labelers", json={"name": "bench"})
            for run in range(args.runs):
                if run:
                    time.sleep(args.pause)
                print(f"-- run {run} ({'cold' if run == 0 else 'warm'})")
                _run(client, args, seed=run)


def _run(client: Any, args: argparse.Namespace, *, seed: int) -> None:
    t0 = time.perf_counter()
    response = client.post("/api/executions", json={"task": args.task, "seed": seed,
                                                    "initial_state_from": args.mode},
                           headers={"X-Knotlab-Labeler": "bench"})
    assert response.status_code == 201, response.text
    eid = response.json()["id"]
    print(f"POST /api/executions ({args.mode}, ranked): {time.perf_counter() - t0:.2f} s")
    first = None
    while True:
        current = client.get(f"/api/executions/{eid}/current").json()
        n = current["progress"]["done"] + current["progress"]["error"]
        if n >= 1 and first is None:
            first = time.perf_counter() - t0
            print(f"first candidate simulated: {first:.2f} s")
        if n >= min(args.count, current["progress"]["n_candidates"]):
            break
        time.sleep(0.1)
    total = time.perf_counter() - t0
    sims = [c["sim_seconds"] for c in current["candidates"] if c["sim_seconds"] is not None]
    print(f"{n} candidates simulated: {total:.2f} s (per candidate in a worker: "
          f"{min(sims):.1f}-{max(sims):.1f} s)")
    print([(c["segment"], c["knot_type"], c["failure_cause"]) for c in current["candidates"] if c["status"] == "done"])
    # the labeler moves on: else the server would prepare this execution's likely next step meanwhile
    client.post(f"/api/executions/{eid}/skip", headers={"X-Knotlab-Labeler": "bench"})


if __name__ == "__main__":
    main()
