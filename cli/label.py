"""``knotlab label --auto``: executions labelled automatically, written as a labels HDF5 (the app's
export layout, default ``runs/<task>/labels.h5``), saved every minute; ``--resume`` continues an
interrupted or shorter run of the same starts and labeler.

Three labelers: the judging expert (default; ``core.learning.expert``: the best of the 10 cheapest
candidates, judged by rollouts, in DAgger-style rounds), the search teacher (``--labeler search
--model M``; ``core.learning.search_teacher``: the path lookahead takes to the knot) and the older
search oracle (``--labeler oracle``; ``core.learning.oracle``, its options the task's
``TASK_ORACLE_DEFAULTS`` unless given). The app's ``auto_label`` job draws the same starts from the
same seed (``server.jobs.auto_label_job``).
"""

from __future__ import annotations

import argparse
import hashlib
import time
from pathlib import Path
from typing import Any

from cli import common
from cli.main import CliError

CHECKPOINT_SECONDS = 60.0


def run_label(args: argparse.Namespace) -> int:
    if not args.auto:
        raise CliError("only automatic labelling is available here (--auto); people label in `knotlab serve`")
    if args.n < 1:
        raise CliError("--n must be >= 1")
    from core.benchmark.evaluate import EpisodeConfig
    from core.learning.labels import LabelSet, merge_label_sets, read_labels, write_labels
    from core.learning.oracle import LABEL_SEED, OracleParams, label_many
    from core.provenance import sha256_file

    task = common.task_spec(args.task)
    library = common.library_path(args)
    out = Path(args.out) if args.out else common.labels_path(args)
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.resume and args.append:
        raise CliError("--resume continues the executions in --out, --append adds new ones: pick one")
    if args.labeler == "oracle" and args.bootstrap is not None and (
            args.bootstrap < 0 or (args.bootstrap and args.guide)):
        raise CliError(f"--bootstrap {args.bootstrap}: give a round size >= 1 (0: no rounds), and no --guide (the "
                       "rounds train their own guides)")
    seed = LABEL_SEED if args.seed is None else args.seed
    # how the executions were drawn and labelled: what --resume must match
    made_by: dict[str, int | str] = {"oracle_seed": seed, "library_sha256": sha256_file(library)}
    if args.labeler == "expert":
        expert = _expert_params(args)
        made_by.update(labeler="expert", expert_n_candidates=expert.n_candidates, expert_n_rollouts=expert.n_rollouts,
                       expert_rounds=args.rounds)
    elif args.labeler == "search":
        params = _search_params(args, library)
        made_by.update(labeler="search", search_width=params.width, search_depth=params.depth,
                       search_model_sha1=hashlib.sha1(params.model.encode()).hexdigest())
        made_by["search_rounds"] = args.rounds or 0
    else:
        if args.rounds is not None or args.rollouts is not None:
            raise CliError("--rounds, --rollouts: options of --labeler expert")
        given = [f"--{o}" for o in SEARCH_ONLY if getattr(args, o) is not None]
        if given:
            raise CliError(f"{', '.join(given)}: options of --labeler search (the oracle's Q-model is --guide)")
        _oracle_defaults(args, task.name)
        try:
            params = OracleParams(n_candidates=args.n_candidates or 8, max_simulations=args.max_simulations,
                                  broaden=OracleParams.parse_broaden(args.broaden),
                                  guide=read_guide(args.guide, library))
        except ValueError as error:
            raise CliError(f"oracle options: {error}") from None  # names --broaden, --n-candidates, ...
        made_by.update(oracle_n_candidates=params.n_candidates, oracle_max_simulations=params.max_simulations)
        if params.broaden:
            made_by["oracle_broaden"] = args.broaden
        if params.guide:
            made_by["oracle_guide_sha1"] = hashlib.sha1(params.guide.encode()).hexdigest()
        if args.bootstrap:
            made_by["oracle_bootstrap"] = args.bootstrap
    kept = _resumable(out, task.name, args.n, made_by) if args.resume else LabelSet((), (), task.name)
    done_ids = {r.execution_id for r in kept.runs}
    done_ids |= {f.execution_id for f in kept.failures if f.execution_id is not None}
    if len(done_ids) >= args.n:  # leave the file as it is (not even its creation time changes)
        print(f"{out}: all {args.n} executions are labelled already; nothing to do")
        return 0
    bar = common.progress_bar(args.n, f"{args.labeler} {task.name}", "execution")
    bar.update(len(done_ids))
    results: list[Any] = []
    found = sims = 0
    last_write = time.perf_counter()

    def labelled() -> LabelSet:
        # a run that found no knot keeps only its failure states, as loose failures of its execution
        runs = [*kept.runs, *(r.run for r in results if r.found)]
        loose = [*kept.failures, *(f for r in results if not r.found for f in r.run.failure_states)]
        return LabelSet(tuple(sorted(runs, key=lambda r: r.execution_id)),
                        tuple(sorted(loose, key=lambda f: f.execution_id or 0)), task.name)

    def done(result: Any) -> None:
        nonlocal found, sims, last_write
        results.append(result)
        found += int(result.found)
        sims += result.n_simulations
        bar.update(1)
        bar.set_postfix(found=found, sims=sims)
        if not args.append and time.perf_counter() - last_write > CHECKPOINT_SECONDS:
            write_labels(labelled(), out, attrs=made_by)  # an interrupted run resumes from here (--resume)
            last_write = time.perf_counter()

    def next_round(index: int, ids: range, guided: bool) -> None:
        if args.labeler == "expert":
            how = ("rollouts by, and starts where goes wrong, a bias_cost model of the earlier rounds" if guided
                   else "nearest-neighbour rollouts")
        elif args.labeler == "search":
            how = ("starts a few actions into the runs of a bias_cost model of the earlier rounds" if guided
                   else "from the drawn starts")
        else:
            how = "guided by a bias_cost model of the earlier rounds" if guided else "unguided"
        bar.write(f"round {index}: executions {ids.start}-{ids.stop - 1}, {how}")

    t0 = time.perf_counter()
    config = EpisodeConfig.for_task(task.name)
    executor = common.open_executor(args)
    try:
        if args.labeler == "expert":
            from core.learning.oracle_bootstrap import label_bootstrapped

            label_bootstrapped(library, config, n=args.n, every=args.rounds or args.n, seed=seed, params=expert,
                               kept=kept, executor=executor, on_round=next_round, on_result=done)
        elif args.labeler == "search" and args.rounds:
            from core.learning.oracle_bootstrap import label_bootstrapped

            label_bootstrapped(library, config, n=args.n, every=args.rounds, seed=seed, params=params, kept=kept,
                               executor=executor, on_round=next_round, on_result=done)
        elif args.bootstrap:
            from core.learning.oracle_bootstrap import label_bootstrapped

            label_bootstrapped(library, config, n=args.n, every=args.bootstrap, seed=seed, params=params, kept=kept,
                               executor=executor, on_round=next_round, on_result=done)
        else:
            label_many(library, config, n=args.n, seed=seed, params=params, executor=executor, skip=done_ids,
                       on_result=done)
    finally:
        executor.close()
        bar.close()
    wall = time.perf_counter() - t0
    new = labelled()
    if args.append and out.exists():
        write_labels(merge_label_sets([read_labels(out), new]), out)  # mixed origins: nothing to resume
    else:
        write_labels(new, out, attrs=made_by)
    n_steps = sum(len(r.run.steps) for r in results if r.found)
    resumed = f" (resumed: {len(done_ids)} executions were already labelled)" if done_ids else ""
    print(f"wrote {out}: {found}/{len(results)} new executions reached the knot ({n_steps} labelled steps, "
          f"{len(new.all_failures)} failure states in file){resumed}; {sims} simulations in {wall:.0f} s "
          f"({sims / max(wall, 1e-9):.2f} sim/s, {wall / max(len(results), 1):.1f} s per execution, "
          f"{executor.workers} workers)")
    return 0


ORACLE_ONLY = ("max_simulations", "broaden", "guide", "bootstrap")
EXPERT_ONLY = ("rollouts", "n_candidates")  # --rounds: the expert's and the search teacher's
SEARCH_ONLY = ("model", "width", "depth")


def _search_params(args: argparse.Namespace, library: str) -> Any:
    """The search teacher's parameters (its lookahead's model, width and depth)."""
    from core.learning.search_teacher import SearchTeacherParams

    given = [f"--{o.replace('_', '-')}" for o in (*ORACLE_ONLY, *EXPERT_ONLY) if getattr(args, o) is not None]
    if given:
        raise CliError(f"{', '.join(given)}: not options of --labeler search (it has --model, --width, --depth, "
                       "--rounds)")
    if args.rounds is not None and args.rounds < 0:
        raise CliError(f"--rounds {args.rounds}: give a round size >= 1 (0: one round)")
    if not args.model:
        raise CliError("--labeler search needs --model: the Q-model of its lookahead (knotlab train "
                       "--features bias_cost_landmarks --C 100 --D 100 makes Table I's)")
    try:
        return SearchTeacherParams(model=read_guide(args.model, library, option="--model"),
                                   width=3 if args.width is None else args.width,
                                   depth=3 if args.depth is None else args.depth)
    except ValueError as error:
        raise CliError(f"search teacher options (--width, --depth): {error}") from None


def _expert_params(args: argparse.Namespace) -> Any:
    """The judging expert's parameters from the options (the oracle's own are refused, by name)."""
    from core.learning.expert import ROUND_SIZE, ExpertParams

    given = [f"--{o.replace('_', '-')}" for o in (*ORACLE_ONLY, *SEARCH_ONLY) if getattr(args, o) is not None]
    if given:
        raise CliError(f"{', '.join(given)}: not options of the expert (it has --n-candidates, --rollouts, --rounds)")
    if args.rounds is None:
        args.rounds = ROUND_SIZE
    if args.rounds < 0:
        raise CliError(f"--rounds {args.rounds}: give a round size >= 1 (0: one round)")
    try:
        return ExpertParams(n_candidates=10 if args.n_candidates is None else args.n_candidates,
                            n_rollouts=3 if args.rollouts is None else args.rollouts)
    except ValueError as error:
        raise CliError(f"expert options (--n-candidates, --rollouts): {error}") from None


def _oracle_defaults(args: argparse.Namespace, task: str) -> None:
    """Fill the oracle options not given with the task's (core.learning.oracle.TASK_ORACLE_DEFAULTS); a
    ``--guide`` of one's own replaces the bootstrap rounds' guides."""
    from core.learning.oracle import TASK_ORACLE_DEFAULTS

    default = TASK_ORACLE_DEFAULTS[task]
    if args.max_simulations is None:
        args.max_simulations = default.max_simulations
    if args.broaden is None:
        args.broaden = default.broaden
    if args.bootstrap is None:
        args.bootstrap = 0 if args.guide else default.bootstrap


def read_guide(path: str | None, library: str, *, option: str = "--guide") -> str:
    """The text of a Q-model file (``option``'s), checked to be one trained on ``library``."""
    if not path:
        return ""
    from core.demos.library import read_library
    from core.learning.qmodel import QModel

    try:
        text = Path(path).read_text()
        spec = QModel.from_json(text).provenance.get("features")
    except (OSError, ValueError, KeyError) as error:
        raise CliError(f"{option} {path}: not a readable Q-model ({error})") from None
    if not isinstance(spec, dict) or spec.get("library_names") != list(read_library(library).names):
        raise CliError(f"{option} {path}: not trained on the library {library} (knotlab train makes one)")
    return text


def _resumable(path: Path, task: str, n: int, made_by: dict[str, int | str]) -> Any:
    """The oracle labels already in ``path``, checked to be executions 0..n-1 made as ``made_by`` says
    (files from before these attributes were written, or before ``library_sha256`` was, are checked by
    what they record and their runs' seeds)."""
    from core.benchmark.tasks import draw_seeds
    from core.learning.labels import LabelSet, read_label_attrs, read_labels

    if not path.exists():
        return LabelSet((), (), task)
    attrs = read_label_attrs(path)
    # what files without these attributes were made with
    default: dict[str, int | str] = {"labeler": "oracle", "oracle_broaden": "", "oracle_guide_sha1": "",
                                     "oracle_bootstrap": 0, "search_rounds": 0}
    recorded = {**default, **attrs}
    asked = {**default, **made_by}

    def show(value: object) -> str:
        return repr(value) if isinstance(value, str) else str(value)

    differ = [f"{k} {show(recorded[k])} (asked: {show(v)})" for k, v in asked.items()
              if k in recorded and recorded[k] != v and k != "search_rounds"]  # (checked below)
    if differ:
        raise CliError(f"{path} was labelled with {', '.join(differ)}: cannot resume into it")
    labels = read_labels(path).for_task(task)
    if "oracle_seed" not in attrs and not labels.runs:
        raise CliError(f"{path} does not say how its executions were drawn: cannot resume into it")
    seeds = draw_seeds(int(made_by["oracle_seed"]), n)
    for r in labels.runs:
        if r.source != "oracle" or not 0 <= r.execution_id < n or r.seed != seeds[r.execution_id]:
            raise CliError(f"{path} holds execution {r.execution_id} (seed {r.seed}) that is not execution "
                           f"{r.execution_id} of these starts: cannot resume into it")
    if any(f.execution_id is None or not 0 <= f.execution_id < n for f in labels.failures):
        raise CliError(f"{path} holds failure states of no execution below --n {n}: cannot resume into it")
    # one round of the search teacher is the first round of rounds of K as long as its executions are below K
    had, rounds = int(recorded["search_rounds"]), int(asked["search_rounds"])
    if had != rounds and had:
        raise CliError(f"{path} was labelled with search_rounds {had} (asked: {rounds}): cannot resume into it")
    ids = [r.execution_id for r in labels.runs] + [f.execution_id or 0 for f in labels.failures]
    if had != rounds and any(i >= rounds for i in ids):
        raise CliError(f"{path} was labelled in one round, beyond the first round of --rounds {rounds}: cannot "
                       "resume into it")
    return labels


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("label", help="label executions automatically (judging expert, search teacher or "
                                            "search oracle)")
    common.add_options(p)
    p.add_argument("--auto", action="store_true", help="label with the simulator (required)")
    p.add_argument("--labeler", choices=["expert", "search", "oracle"], default="expert",
                   help="expert: the best of the cheapest candidates, judged by rollouts (default); search: the "
                        "path lookahead with --model takes to the knot; oracle: the first candidate of a "
                        "depth-first search that leads to the knot")
    p.add_argument("--n", type=int, required=True, help="executions to label")
    p.add_argument("--seed", type=int, help="seed of the perturbed starts (default 3000)")
    p.add_argument("--out", help="labels HDF5 (default runs/<task>/labels.h5)")
    p.add_argument("--append", action="store_true", help="add to an existing labels file")
    p.add_argument("--resume", action="store_true",
                   help="continue the same seed's executions in --out (after an interruption, or to a larger --n)")
    p.add_argument("--n-candidates", type=int, help="candidates simulated per state (expert 10, oracle 8)")
    p.add_argument("--rollouts", type=int, help="expert: intermediate candidates judged by a rollout (default 3)")
    p.add_argument("--rounds", type=int, metavar="K",
                   help="expert: DAgger-style rounds of K executions, each after the first judged by and starting "
                        "where a model of the earlier rounds goes wrong (default 30; 0: one round); search: "
                        "rounds of K, each after the first starting a few actions into a model of the earlier "
                        "rounds' own runs (default: one round)")
    p.add_argument("--model", help="search: the Q-model (knotlab train) of the teacher's lookahead")
    p.add_argument("--width", type=int, help="search: the lookahead's beam width (default 3)")
    p.add_argument("--depth", type=int, help="search: the lookahead's depth (default 3)")
    p.add_argument("--max-simulations", type=int, help="simulations per execution's search (default: the task's; "
                   "overhand 30, figure_eight 20)")
    p.add_argument("--broaden", metavar="W1,W2",
                   help="narrower search passes first, e.g. 2,4 (iterative broadening; \"\": one pass; default: "
                        "the task's, figure_eight 2,4)")
    p.add_argument("--guide", metavar="MODEL",
                   help="Q-model (knotlab train) whose Q-values order each state's candidates "
                        "(default: registration cost)")
    p.add_argument("--bootstrap", type=int, metavar="K",
                   help="label in rounds of K executions, each guided by a bias_cost model trained on the "
                        "rounds before (core/learning/oracle_bootstrap.py; 0: no rounds; default: the task's, "
                        "figure_eight 30)")
    common.add_executor_options(p)
    p.set_defaults(func=run_label)
