"""Where episodes leave the teacher's step order: per step, how often the k-th action is that step's
segment and, when the episode had got that far, how often it did the step.

    .venv/bin/python scripts/step_chain.py --task figure_eight EPISODES.json [more.json ...]

An episode is *on the chain* at action k when its actions 0..k-1 were the library's steps 0..k-1 in
order and each did its step. Episode files hold no rope states, so "did its step" is read from what
they do hold: the step's crossing count (1 after a loop, 2 after a figure-eight's wrap) and, for the
knot-tying step, the loose knot. That is coarser than the teacher's checks (``KnotScript.check``),
which also look at which strand is on top.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

# per task: (crossing count, knot) that each step before the last leaves, then the goal knot
CHAIN: dict[str, tuple[tuple[int | None, str | None], ...]] = {
    "overhand": ((1, None), (None, "overhand")),
    "figure_eight": ((1, None), (2, None), (None, "figure_eight")),
}


def did_step(record: dict[str, Any], want: tuple[int | None, str | None]) -> bool:
    crossings, knot = want
    return (record["failure"] is None and (crossings is None or record["n_crossings"] == crossings)
            and (knot is None or record["knot"] == knot))


def chain_counts(episodes: list[dict[str, Any]], task: str) -> list[tuple[int, int, int]]:
    """Per step k: (episodes on the chain at action k, of them taking a step-k segment, of those doing it)."""
    out = []
    on_chain = list(episodes)
    for k, want in enumerate(CHAIN[task]):
        took = [e for e in on_chain if len(e["steps"]) > k and int(e["steps"][k]["action"][-2:]) == k]
        did = [e for e in took if did_step(e["steps"][k], want)]
        out.append((len(on_chain), len(took), len(did)))
        on_chain = did
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True, choices=sorted(CHAIN))
    parser.add_argument("episodes", nargs="+", help="episode JSON files (knotlab eval --json)")
    args = parser.parse_args()
    for path in args.episodes:
        with open(path) as f:
            episodes = json.load(f)["episodes"]
        parts = [f"step {k}: {took}/{on} take it, {did} do it" for k, (on, took, did) in
                 enumerate(chain_counts(episodes, args.task))]
        print(f"{path}: " + "; ".join(parts) + f"; {sum(e['success'] for e in episodes)}/{len(episodes)} succeed")


if __name__ == "__main__":
    main()
