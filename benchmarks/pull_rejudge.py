"""Re-judge the successes of a committed evaluation with the pull test (``core.sim.pull``).

    python benchmarks/pull_rejudge.py [--episodes docs/results/overhand/episodes/nn_eval100.json]
                                      [--n 20] [--seed 0]

A sample of ``n`` successful episodes (drawn with ``np.random.default_rng(seed)``) is replayed: the
recorded actions from the episode's start state of the shipped split, each through
``core.benchmark.mdp.Transition`` with the task's pull test, until the loose goal knot (the old
success criterion), a failure or the end of the actions. A replay need not be bit-identical to
the recorded run on another CPU: the script reports how many replays reach the loose knot again
and how many of those knots pass the pull -- and, for comparison, how many pass a pull that first
raises the ends ``--compare-lift`` (2 cm: the protocol of the first measurement). One process.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", default=str(ROOT / "docs/results/overhand/episodes/nn_eval100.json"))
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--compare-lift", type=float, default=0.02)
    args = ap.parse_args()
    import dataclasses

    import numpy as np

    from core.benchmark.evaluate import EpisodeConfig, read_result
    from core.benchmark.mdp import Transition
    from core.benchmark.tasks import get_task, load_states
    from core.datasets import data_path
    from core.demos.library import read_library
    from core.knots import analyze
    from core.sim.pull import pull_test
    from core.sim.world import RopeWorld

    result = read_result(args.episodes)
    config = EpisodeConfig.for_task(result.task)
    split = result.states or "eval"
    states = load_states(result.task, split)
    library = {s.name: s for s in read_library(data_path(get_task(result.task).library_file))}
    successes = [e for e in result.episodes if e.success]
    rng = np.random.default_rng(args.seed)
    sample = sorted(rng.choice(len(successes), size=min(args.n, len(successes)), replace=False).tolist())
    print(f"{args.episodes}: {result.policy.get('label', result.policy)} on {result.task}/{split}, "
          f"{len(successes)}/{len(result.episodes)} successes ({result.judged_by} verdicts); replaying {len(sample)}")
    assert config.mdp.pull is not None
    raised = dataclasses.replace(config.mdp.pull, lift=args.compare_lift)
    loose_again = passed = passed_raised = 0
    reasons: list[str] = []
    t0 = time.perf_counter()
    with Transition(config.mdp) as transition, RopeWorld(config.mdp.rope) as other:
        for k in sample:
            episode = successes[k]
            state = states.states[episode.index]
            what = "no loose knot"
            for step, name in enumerate(episode.actions):
                out = transition(state, library[name])
                if out.failure is not None:
                    what = f"failed at step {step + 1}: {out.failure}"
                    break
                if out.loosely_reached(config.goal):
                    loose_again += 1
                    assert out.pulled is not None
                    passed += out.pulled.passed
                    compare = pull_test(other, out.next_state, goal=config.goal, params=raised)
                    passed_raised += compare.passed
                    under = analyze(out.next_state.nodes(), closure="under").knot_type
                    what = (f"loose {out.knot} ({out.n_crossings} crossings, closed under: {under}) at step "
                            f"{step + 1}/{episode.n_actions}; pull: {'passed' if out.pulled.passed else 'REJECTED'} "
                            f"({out.pulled.knot_over}/{out.pulled.knot_under}, pulled "
                            f"{100 * out.pulled.pulled_distance:.0f} cm{', slipped' if out.pulled.slipped else ''}, "
                            f"{out.pulled.wall_seconds:.1f} s); raised {100 * args.compare_lift:g} cm: "
                            f"{'passed' if compare.passed else 'REJECTED'} ({compare.knot_over}/{compare.knot_under})")
                    if not out.pulled.passed:
                        reasons.append(f"episode {episode.index}: {out.pulled.reason}")
                    break
                state = out.next_state
            print(f"episode {episode.index} ({', '.join(episode.actions)}): {what}", flush=True)
    print(f"\nreplayed {len(sample)} recorded successes in {time.perf_counter() - t0:.0f} s: {loose_again} reach the "
          f"loose {config.goal} knot again, {passed} of those pass the pull test "
          f"({passed_raised} with the ends raised {100 * args.compare_lift:g} cm first)")
    for r in reasons:
        print(f"  rejected: {r}")


if __name__ == "__main__":
    main()
