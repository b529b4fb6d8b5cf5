"""Does a reliability that depends on the state predict a transfer better than one averaged over starts?

    python benchmarks/pair_rates.py --task figure_eight --step 0 --copies 2 --workers 2 --out runs/pair_rates.json \
        --episodes E.json ...

Replays every demonstration segment a of ``--step`` from ``--copies`` perturbed copies of *every* other
demonstration's start b of that step (``core.learning.replay_rates.replay_once``; copy k of the pair is
drawn by ``np.random.default_rng([seed, a, 1000 b + k])``, so more copies extend fewer), and stores the
outcomes in ``--out`` (resumed from there if interrupted). With ``--episodes`` (``knotlab eval --json``
files on the shipped ``eval`` or ``holdout`` states, ``--step 0``), it scores each episode's first action
two ways against whether it made the step:

- ``averaged``: a's successes over its replays from all other starts (the cross-start rate);
- ``local``: the same with pair (a, b) weighted by exp(-(r(s, b) - min_b r(s, b)) / bandwidth), r
  the cheap registration cost of start b's cloud onto the episode's start cloud s: the starts that look
  like s count most.

Prints the correlation of each score with the outcome and the AUC (the chance that a random success
scores above a random failure).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def pair_jobs(task: str, library_path: str, step: int, copies: int, seed: int) -> list[tuple]:
    from core.demos.library import read_library
    from core.learning.replay_rates import other_starts

    library = read_library(library_path)
    mine = [a for a, seg in enumerate(library.segments) if seg.step == step and seg.kind == "demo"]
    return [(task, library_path, a, b * 1000 + k, seed, b) for a in mine for b in other_starts(library, a)
            for k in range(copies)]


def run_pairs(jobs: list[tuple], out: Path, workers: int) -> dict[str, bool | None]:
    """Outcome per job ("a,b,c"), resumed from ``out`` and written back every 20 replays."""
    from tqdm import tqdm

    from core.learning.replay_rates import replay_once
    from core.parallel.executor import make_executor

    done: dict[str, bool | None] = json.loads(out.read_text())["outcomes"] if out.is_file() else {}
    todo = [job for job in jobs if f"{job[2]},{job[5]},{job[3]}" not in done]
    with make_executor(kind="local", workers=workers) as executor, tqdm(total=len(jobs), initial=len(jobs) - len(todo),
                                                                         unit="replay") as bar:
        for n, (i, ok) in enumerate(executor.map(replay_once, todo), start=1):
            job = todo[i]
            done[f"{job[2]},{job[5]},{job[3]}"] = ok
            bar.update()
            if n % 20 == 0 or n == len(todo):
                out.write_text(json.dumps({"outcomes": done}) + "\n")
    return done


def auc(score: np.ndarray, outcome: np.ndarray) -> float:
    pos, neg = score[outcome], score[~outcome]
    return float((pos[:, None] > neg[None, :]).mean() + 0.5 * (pos[:, None] == neg[None, :]).mean())


def main() -> None:
    from core.benchmark.evaluate import EpisodeConfig
    from core.benchmark.mdp import observe
    from core.benchmark.tasks import TASKS, load_states
    from core.datasets import data_path
    from core.demos.library import read_library
    from core.learning.features import FeatureExtractor
    from scripts.step_chain import CHAIN, did_step

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="figure_eight", choices=sorted(TASKS))
    parser.add_argument("--step", type=int, default=0)
    parser.add_argument("--copies", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, required=True, help="pair outcomes JSON (resumed if it exists)")
    parser.add_argument("--episodes", nargs="*", default=[], help="episode JSON files on eval or holdout states")
    parser.add_argument("--bandwidths", default="0.02,0.05,0.1",
                        help="registration-cost bandwidths of the local weights, comma-separated")
    args = parser.parse_args()
    if args.episodes and args.step != 0:
        sys.exit("--episodes: first actions are step-0 segments; use it with --step 0")
    library_path = str(data_path(TASKS[args.task].library_file))
    library = read_library(library_path)
    outcomes = run_pairs(pair_jobs(args.task, library_path, args.step, args.copies, args.seed), args.out, args.workers)
    n_ab = np.zeros((len(library), len(library)))
    succ_ab = np.zeros_like(n_ab)
    for key, ok in outcomes.items():
        a, b, _ = (int(x) for x in key.split(","))
        n_ab[a, b] += ok is not None
        succ_ab[a, b] += ok is True
    print(f"step {args.step}: {int(succ_ab.sum())} of {int(n_ab.sum())} pair replays did the step")
    if not args.episodes:
        return
    mdp = EpisodeConfig.for_task(args.task).mdp
    extractor = FeatureExtractor(library, "bias_cost")
    starts = [b for b, seg in enumerate(library.segments) if seg.step == args.step and seg.kind == "demo"]
    bandwidths = [float(x) for x in args.bandwidths.split(",")]
    averaged, made = [], []
    local: dict[float, list[float]] = {h: [] for h in bandwidths}
    for path in args.episodes:
        result = json.loads(Path(path).read_text())
        states = load_states(args.task, result["states"]).states
        for episode in result["episodes"]:
            a = library.index(episode["steps"][0]["action"])
            cost_b = extractor.analyze(observe(states[episode["index"]], mdp)).cost_a[starts]
            averaged.append(succ_ab[a].sum() / max(n_ab[a].sum(), 1))
            for h in bandwidths:
                w_b = np.exp(-(cost_b - cost_b.min()) / h)
                local[h].append((w_b * succ_ab[a, starts]).sum() / max((w_b * n_ab[a, starts]).sum(), 1e-12))
            made.append(did_step(episode["steps"][0], CHAIN[args.task][0]))
    outcome = np.array(made)
    print(f"{len(made)} episodes, {int(outcome.sum())} made the step with their first action")
    scores = [("averaged", averaged)] + [(f"local, bandwidth {h:g}", local[h]) for h in bandwidths]
    for label, score in ((label, np.array(values)) for label, values in scores):
        print(f"  {label}: r = {np.corrcoef(score, outcome)[0, 1]:.2f}, AUC = {auc(score, outcome):.2f}")


if __name__ == "__main__":
    main()
