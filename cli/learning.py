"""``knotlab label | train | eval | tune | report``: labels, MMQE models and benchmark evaluations as files.

Defaults put everything under ``runs/<task>/``: ``labels.h5`` (oracle labels, the app's export
layout), ``models/<feature set>_C<C>_D<D>.json`` (``QModel``), ``eval/*.json`` (per-episode
results), ``tune_*.json``; ``knotlab report`` writes ``report/README.md`` and PNG plots.
Tuning reads only the holdout split; the report evaluates only on the evaluation split and prints
only numbers it measured (missing cells say "not run").
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shlex
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

from cli.main import CliError

PAPER = {  # Table I and II of the paper, for side-by-side reference only
    "overhand": {"nn": 70, "reactive": 82, "reactive_ee": 80, "lookahead_w2_d5": 87, "lookahead_w3_d3": 88,
                 "n40": 77.0, "n80": 79.3},
    "figure_eight": {"nn": 54, "reactive": 59, "reactive_ee": 63, "lookahead_w2_d5": 61, "lookahead_w3_d3": 76,
                     "n40": 53.3, "n80": 57.3},
}
# Table I rows: name -> (policy kind, feature set, width, depth, D of the paper's tuned values).
TABLE1 = {
    "nn": ("nn", None, 0, 0, None),
    "reactive": ("reactive", "bias_cost", 0, 0, 1.0),
    "reactive_ee": ("reactive", "bias_cost_ee", 0, 0, 1.0),
    "lookahead_w2_d5": ("lookahead", "bias_cost_landmarks", 2, 5, 100.0),
    "lookahead_w3_d3": ("lookahead", "bias_cost_landmarks", 3, 3, 100.0),
}


def _tqdm(total: int, desc: str, unit: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True)


def _task(name: str) -> Any:
    from core.benchmark.tasks import get_task

    try:
        return get_task(name)
    except ValueError as error:
        raise CliError(str(error)) from None


def _library_path(args: argparse.Namespace) -> str:
    if getattr(args, "library", None):
        path = Path(args.library)
        if not path.is_file():
            raise CliError(f"no library file at {path}")
        return str(path)
    from core.datasets import data_path

    try:
        return str(data_path(_task(args.task).library_file))
    except FileNotFoundError as error:
        raise CliError(f"{error} (build it with the library builder or pass --library)") from None


def _run_dir(args: argparse.Namespace) -> Path:
    return Path(getattr(args, "runs_dir", None) or "runs") / args.task


def _labels_path(args: argparse.Namespace) -> Path:
    return Path(args.labels) if getattr(args, "labels", None) else _run_dir(args) / "labels.h5"


def _fmt(x: float) -> str:
    return f"{x:g}"


def model_file_name(feature_set: str, C: float, D: float, subset: str = "") -> str:
    return f"{feature_set}_C{_fmt(C)}_D{_fmt(D)}{subset}.json"


def _workers(args: argparse.Namespace) -> int:
    return int(args.workers) if getattr(args, "workers", None) else (os.cpu_count() or 1)


# ----------------------------------------------------------------------------------------------
# label


def run_label(args: argparse.Namespace) -> int:
    if not args.auto:
        raise CliError("only automatic labelling is available here (--auto); people label in `knotlab serve`")
    if args.n < 1:
        raise CliError("--n must be >= 1")
    from core.benchmark.evaluate import EpisodeConfig
    from core.learning.labels import LabelSet, merge_label_sets, read_labels, write_labels
    from core.learning.oracle import LABEL_SEED, OracleParams, label_many

    task = _task(args.task)
    library = _library_path(args)
    out = Path(args.out) if args.out else _labels_path(args)
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.resume and args.append:
        raise CliError("--resume continues the executions in --out, --append adds new ones: pick one")
    if args.bootstrap is not None and (args.bootstrap < 0 or (args.bootstrap and args.guide)):
        raise CliError(f"--bootstrap {args.bootstrap}: give a round size >= 1 (0: no rounds), and no --guide (the "
                       "rounds train their own guides)")
    _oracle_defaults(args, task.name)
    if args.guide_picks != "order" and not (args.guide or args.bootstrap):
        raise CliError(f"--guide-picks {args.guide_picks}: needs a guide (--guide or --bootstrap)")
    seed = LABEL_SEED if args.seed is None else args.seed
    try:
        params = OracleParams(n_candidates=args.n_candidates, max_simulations=args.max_simulations,
                              broaden=OracleParams.parse_broaden(args.broaden), guide=_guide_json(args.guide, library),
                              guide_picks=args.guide_picks)
    except ValueError as error:
        raise CliError(f"oracle options: {error}") from None  # names --broaden, --n-candidates or --max-simulations
    # how the executions were drawn and searched: what --resume must match
    made_by: dict[str, int | str] = {"oracle_seed": seed, "oracle_n_candidates": params.n_candidates,
                                     "oracle_max_simulations": params.max_simulations}
    if params.broaden:
        made_by["oracle_broaden"] = args.broaden
    if params.guide:
        made_by["oracle_guide_sha1"] = hashlib.sha1(params.guide.encode()).hexdigest()
    if args.bootstrap:
        made_by["oracle_bootstrap"] = args.bootstrap
    if args.guide_picks != "order":
        made_by["oracle_guide_picks"] = args.guide_picks
    kept = _resumable(out, task.name, args.n, made_by) if args.resume else LabelSet((), (), task.name)
    done_ids = {r.execution_id for r in kept.runs}
    done_ids |= {f.execution_id for f in kept.failures if f.execution_id is not None}
    if len(done_ids) >= args.n:  # leave the file as it is (not even its creation time changes)
        print(f"{out}: all {args.n} executions are labelled already; nothing to do")
        return 0
    bar = _tqdm(args.n, f"oracle {task.name}", "execution")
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
        guide = "guided by a bias_cost model of the earlier rounds" if guided else "unguided"
        bar.write(f"round {index}: executions {ids.start}-{ids.stop - 1}, {guide}")

    t0 = time.perf_counter()
    config = EpisodeConfig.for_task(task.name)
    try:
        if args.bootstrap:
            from core.learning.oracle_bootstrap import label_bootstrapped

            label_bootstrapped(library, config, n=args.n, every=args.bootstrap, seed=seed, params=params, kept=kept,
                               n_workers=_workers(args), on_round=next_round, on_result=done)
        else:
            label_many(library, config, n=args.n, seed=seed, params=params, n_workers=_workers(args),
                       skip=done_ids, on_result=done)
    finally:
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
          f"{_workers(args)} workers)")
    return 0


CHECKPOINT_SECONDS = 60.0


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


def _guide_json(path: str | None, library: str) -> str:
    """The text of a ``--guide`` Q-model, checked to be one trained on ``library``."""
    if not path:
        return ""
    from core.demos.library import read_library
    from core.learning.qmodel import QModel

    try:
        text = Path(path).read_text()
        spec = QModel.from_json(text).provenance.get("features")
    except (OSError, ValueError, KeyError) as error:
        raise CliError(f"--guide {path}: not a readable Q-model ({error})") from None
    if not isinstance(spec, dict) or spec.get("library_names") != list(read_library(library).names):
        raise CliError(f"--guide {path}: not trained on the library {library} (knotlab train makes one)")
    return text


def _resumable(path: Path, task: str, n: int, made_by: dict[str, int | str]) -> Any:
    """The oracle labels already in ``path``, checked to be executions 0..n-1 made as ``made_by`` says
    (files from before these attributes were written are checked by their runs' seeds alone)."""
    from core.benchmark.tasks import draw_seeds
    from core.learning.labels import LabelSet, read_label_attrs, read_labels

    if not path.exists():
        return LabelSet((), (), task)
    attrs = read_label_attrs(path)
    # what files without these attributes were made with
    default = {"oracle_broaden": "", "oracle_guide_sha1": "", "oracle_bootstrap": 0, "oracle_guide_picks": "order"}
    recorded = {**default, **attrs}
    asked = {**default, **made_by}

    def show(value: object) -> str:
        return repr(value) if isinstance(value, str) else str(value)

    differ = [f"{k} {show(recorded[k])} (asked: {show(v)})" for k, v in asked.items()
              if k in recorded and recorded[k] != v]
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
    return labels


# ----------------------------------------------------------------------------------------------
# train


def _train(task: str, library_path: str, labels_path: Path, feature_set: str, C: float, D: float, out: Path, *,
           subset: list[int] | None = None, quiet: bool = False) -> Path:
    from core.demos.library import read_library
    from core.learning.labels import read_labels
    from core.learning.training import TrainConfig, train_model

    if not labels_path.is_file():
        raise CliError(f"no labels at {labels_path} (run `knotlab label --auto --task {task} --n N` first)")
    labels = read_labels(labels_path).for_task(task)
    if subset is not None:
        labels = labels.subset(subset)
    if not labels.runs:
        raise CliError(f"{labels_path} holds no labelled {task} executions")
    library = read_library(library_path)
    try:
        config = TrainConfig(feature_set=feature_set, C=C, D=D)
    except ValueError as error:
        raise CliError(str(error)) from None
    bar = None if quiet else _tqdm(labels.n_steps + len(labels.all_failures), f"features {feature_set}", "state")
    last = [0]

    def progress(done: int, total: int) -> None:
        if bar is not None:
            bar.update(done - last[0])
            last[0] = done

    t0 = time.perf_counter()
    try:
        model = train_model(library, labels, config, task=task, progress=progress,
                            provenance={"labels": str(labels_path), "library": library_path,
                                        "subset": subset})
    finally:
        if bar is not None:
            bar.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(out)
    fit = model.provenance["fit"]
    if not quiet:
        print(f"wrote {out}: {feature_set}, C={C:g}, D={D:g}, {len(labels.runs)} executions, {labels.n_steps} "
              f"states, {len(labels.all_failures)} failure states; {fit['status']}, objective {fit['objective']:.4g}, "
              f"{time.perf_counter() - t0:.1f} s")
    return out


def run_train(args: argparse.Namespace) -> int:
    task = _task(args.task).name
    subset = None
    suffix = ""
    if args.subset_size is not None:
        from core.learning.labels import read_labels
        from core.learning.training import subsets

        n_runs = len(read_labels(_labels_path(args)).for_task(task).runs)
        subset = subsets(n_runs, args.subset_size, n_subsets=args.subset_index + 1, seed=args.subset_seed)[
            args.subset_index]
        suffix = f"_n{args.subset_size}_s{args.subset_seed}_{args.subset_index}"
    out = Path(args.out) if args.out else _run_dir(args) / "models" / model_file_name(args.features, args.C, args.D,
                                                                                       suffix)
    _train(task, _library_path(args), _labels_path(args), args.features, args.C, args.D, out, subset=subset)
    return 0


# ----------------------------------------------------------------------------------------------
# eval


def resolve_states(task: str, which: str, n: int | None, library_path: str) -> tuple[list[Any], list[int], str]:
    """States, their indices in the set, and a name: ``eval`` / ``holdout`` (shipped) or ``seed:S``."""
    from core.benchmark.tasks import build_state_set, load_states

    if which.startswith("seed:"):
        try:
            seed = int(which.split(":", 1)[1])
        except ValueError:
            raise CliError(f"--states seed:S needs an integer seed, got {which!r}") from None
        from core.demos.library import read_library

        count = n or 10
        states = build_state_set(task, seed, count, library=read_library(library_path), name=which, progress=True)
        return list(states.states), list(range(count)), which
    if which not in ("eval", "holdout"):
        raise CliError(f"--states must be eval, holdout or seed:S, got {which!r}")
    try:
        state_set = load_states(task, which)
    except FileNotFoundError as error:
        raise CliError(str(error)) from None
    count = len(state_set) if n is None else min(n, len(state_set))
    return list(state_set.states[:count]), list(range(count)), which


def _evaluate(task: str, kind: str, library_path: str, model_path: str | None, states: list[Any],
              indices: list[int], states_name: str, out: Path, *, width: int, depth: int, workers: int) -> Any:
    from core.benchmark.evaluate import (
        EpisodeConfig,
        LocalProcessExecutor,
        PolicySpec,
        SerialExecutor,
        evaluate,
        write_result,
    )

    model_json = None
    if kind != "nn":
        if model_path is None:
            raise CliError(f"policy {kind} needs --model")
        if not Path(model_path).is_file():
            raise CliError(f"no model file at {model_path}")
        model_json = Path(model_path).read_text(encoding="utf-8")
    spec = PolicySpec(kind, library_path, model_json, width=width, depth=depth)  # type: ignore[arg-type]
    executor = SerialExecutor() if workers <= 1 else LocalProcessExecutor(workers)
    bar = _tqdm(len(states), f"{spec.label} {task} {states_name}", "episode")
    wins = [0]

    def progress(result: Any) -> None:
        wins[0] += int(result.success)
        bar.update(1)
        bar.set_postfix(success=f"{wins[0]}/{bar.n}")

    try:
        result = evaluate(spec, states, config=EpisodeConfig.for_task(task), executor=executor, progress=progress,
                          indices=indices, states_name=states_name, model_path=model_path)
    finally:
        bar.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    write_result(result, out)
    print(f"{spec.label} on {task} {states_name} ({len(states)} episodes): {result.summary}; "
          f"failures {result.failure_counts()}; {result.wall_seconds:.0f} s wall -> {out}")
    return result


def run_eval(args: argparse.Namespace) -> int:
    task = _task(args.task).name
    library = _library_path(args)
    states, indices, name = resolve_states(task, args.states, args.n, library)
    _evaluate(task, args.policy, library, args.model, states, indices, name, Path(args.json),
              width=args.width, depth=args.depth, workers=_workers(args))
    return 0


# ----------------------------------------------------------------------------------------------
# tune


def _grid(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise CliError(f"bad grid {text!r}: comma-separated numbers expected") from None


def run_tune(args: argparse.Namespace) -> int:
    task = _task(args.task).name
    library = _library_path(args)
    states, indices, _ = resolve_states(task, "holdout", args.n, library)  # never the evaluation split
    rows = []
    for C in _grid(args.C_grid):
        for D in _grid(args.D_grid):
            model = _run_dir(args) / "models" / model_file_name(args.features, C, D)
            if not model.exists():
                _train(task, library, _labels_path(args), args.features, C, D, model, quiet=True)
            label = args.policy if args.policy != "lookahead" else f"lookahead_w{args.width}_d{args.depth}"
            out = _run_dir(args) / "tune" / f"{label}_{model.stem}_holdout{len(states)}.json"
            result = _evaluate(task, args.policy, library, str(model), states, indices, "holdout", out,
                               width=args.width, depth=args.depth, workers=_workers(args))
            rows.append({"C": C, "D": D, "model": str(model), "result": str(out), **result.summary.to_dict()})
    best = max(rows, key=lambda r: (r["rate"], -abs(r["C"] - 100), -r["D"]))  # ties: near paper's C, smaller D
    label = args.policy if args.policy != "lookahead" else f"lookahead_w{args.width}_d{args.depth}"
    out = Path(args.out) if args.out else _run_dir(args) / f"tune_{label}_{args.features}.json"
    out.write_text(json.dumps({"task": task, "policy": args.policy, "features": args.features, "width": args.width,
                               "depth": args.depth, "states": "holdout", "n": len(states), "grid": rows,
                               "best": best}, indent=1) + "\n")
    for r in rows:
        print(f"C={r['C']:g} D={r['D']:g}: {100 * r['rate']:.1f}% [{100 * r['low']:.1f}, {100 * r['high']:.1f}]")
    print(f"best on holdout: C={best['C']:g}, D={best['D']:g} -> {out}")
    return 0


# ----------------------------------------------------------------------------------------------
# report


def _tuned(run_dir: Path, row: str, feature_set: str) -> tuple[float, float, bool]:
    """(C, D, tuned?) for a Table I row: from a tune file if present, else the paper's values."""
    kind, _, width, depth, paper_d = TABLE1[row]
    label = kind if kind != "lookahead" else f"lookahead_w{width}_d{depth}"
    path = run_dir / f"tune_{label}_{feature_set}.json"
    if path.is_file():
        best = json.loads(path.read_text())["best"]
        return float(best["C"]), float(best["D"]), True
    return 100.0, float(paper_d or 1.0), False


def run_report(args: argparse.Namespace) -> int:
    from core.benchmark.tasks import EVAL_SEED, git_revision
    from core.learning.labels import read_labels
    from core.learning.training import subsets

    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    tasks = args.task or ["overhand", "figure_eight"]
    table1: dict[str, dict[str, Any]] = {}
    table2: dict[str, dict[str, list[Any]]] = {}
    notes: list[str] = []
    sources: list[str] = []
    n_executions: dict[str, int] = {}
    for task_name in tasks:
        ns = argparse.Namespace(**{**vars(args), "task": task_name})
        task = _task(task_name).name
        run_dir = _run_dir(ns)
        library = _library_path(ns)
        labels_path = _labels_path(ns)
        if not labels_path.is_file():
            raise CliError(f"no labels at {labels_path}: run `knotlab label --auto --task {task} --n 130` first")
        states, indices, _ = resolve_states(task, "eval", args.n, library)
        n = len(states)
        labels = read_labels(labels_path).for_task(task)
        n_executions[task] = len(labels.runs)
        sources.append(f"{task}: library `{os.path.relpath(library)}`; labels `{labels_path}` "
                       f"({_n_searched(labels)} executions, {len(labels.runs)} of them to the knot, "
                       f"{labels.n_steps} labelled steps, {len(labels.all_failures)} failure states); "
                       f"the first {n} evaluation states (`core/data/{_task(task).states_file}`, seed {EVAL_SEED})")
        table1[task] = {}
        for row, (kind, fs, width, depth, _d) in TABLE1.items():
            if row not in args.rows:
                continue
            model = None
            if kind != "nn":
                assert fs is not None
                C, D, tuned = _tuned(run_dir, row, fs)
                if not tuned:
                    notes.append(f"{task} {row}: C={C:g}, D={D:g} are the paper's values (no tune file)")
                model_path = run_dir / "models" / model_file_name(fs, C, D)
                if not _trained_on(model_path, labels):
                    _train(task, library, labels_path, fs, C, D, model_path)
                model = str(model_path)
            out = eval_path(run_dir, row, model, n)
            _cached_evaluation(out, states, indices, partial(_evaluate, task, kind, library, model, width=width,
                                                             depth=depth, workers=_workers(ns)))
            table1[task][row] = json.loads(out.read_text())
        if args.table2:
            n_runs = len(labels.runs)
            table2[task] = {}
            C, D, _ = _tuned(run_dir, "reactive", "bias_cost")
            for size in (40, 80):
                if size >= n_runs:
                    notes.append(f"{task}: only {n_runs} labelled executions, Table II size {size} skipped")
                    continue
                cells = []
                for i, subset in enumerate(subsets(n_runs, size, n_subsets=3, seed=args.subset_seed)):
                    model_path = run_dir / "models" / model_file_name("bias_cost", C, D,
                                                                      f"_n{size}_s{args.subset_seed}_{i}")
                    if not _trained_on(model_path, labels.subset(subset)):
                        _train(task, library, labels_path, "bias_cost", C, D, model_path, subset=subset)
                    out = eval_path(run_dir, "reactive", str(model_path), n)
                    _cached_evaluation(out, states, indices, partial(_evaluate, task, "reactive", library,
                                                                     str(model_path), width=0, depth=0,
                                                                     workers=_workers(ns)))
                    cells.append(json.loads(out.read_text()))
                table2[task][str(size)] = cells
            if "reactive" in table1[task]:
                table2[task]["all"] = [table1[task]["reactive"]]
    command = "knotlab " + " ".join(shlex.quote(a) for a in getattr(args, "argv", []))
    md = render_report(tasks, table1, table2, notes, command=command, sources=sources, revision=git_revision())
    (out_dir / "README.md").write_text(md, encoding="utf-8")
    _plots(out_dir, tasks, table1, table2, n_executions)
    print(f"wrote {out_dir / 'README.md'} and plots")
    return 0


def _trained_on(model_path: Path, labels: Any) -> bool:
    """Whether the report's cached model exists and was fitted to these labels (by their counts). A
    model fitted to other labels (e.g. before the labels were resumed to a larger --n) is an error,
    not silently reused: its evaluations, cached under its name, would be stale too."""
    if not model_path.exists():
        return False
    fitted = json.loads(model_path.read_text(encoding="utf-8"))["provenance"]
    counts = (len(labels.runs), labels.n_steps, len(labels.all_failures))
    if (fitted.get("n_runs"), fitted.get("n_steps"), fitted.get("n_failure_states")) != counts:
        raise CliError(f"{model_path} was fitted to {fitted.get('n_runs')} executions, the labels now hold "
                       f"{counts[0]}: move {model_path.parent.parent}/models and eval aside to report afresh")
    return True


def eval_path(run_dir: Path, row: str, model: str | None, n: int) -> Path:
    """Where the report keeps a row's evaluation on the first ``n`` evaluation states: keyed by the
    model file too, so that a retuned or retrained model is evaluated afresh."""
    return run_dir / "eval" / (f"{row}_eval{n}.json" if model is None else f"{row}_{Path(model).stem}_eval{n}.json")


def _cached_evaluation(out: Path, states: list[Any], indices: list[int],
                       evaluate_states: Callable[..., Any]) -> None:
    """Make ``out`` (``<key>_eval{n}.json``, the first ``n`` states) unless it exists, from evaluations
    of the same key (row and model) where possible: episodes are deterministic per state, so the
    first ``n`` episodes of a longer run are the episodes of an ``n``-state run, and a shorter run
    needs only its remaining states evaluated. ``evaluate_states(states, indices, "eval", path)``."""
    from core.benchmark.evaluate import EvaluationResult, read_result, write_result

    if out.exists():
        return
    n = len(states)
    prefix = out.stem.rsplit("_eval", 1)[0] + "_eval"
    sizes = {int(p.stem[len(prefix):]): p for p in out.parent.glob(f"{prefix}*.json") if p.stem[len(prefix):].isdigit()}
    larger = [size for size in sizes if size > n]
    smaller = [size for size in sizes if size < n]
    if larger:
        source_path = sizes[min(larger)]
        source = read_result(source_path)
        episodes = source.episodes[:n]
        extra = {**source.extra, "first_episodes_of": source_path.name}
    elif smaller:
        source_path = sizes[max(smaller)]
        source = read_result(source_path)
        rest_path = out.with_name(f".{out.stem}.rest.json")
        done = len(source.episodes)
        rest = evaluate_states(states[done:], indices[done:], "eval", rest_path)
        rest_path.unlink()
        episodes = (*source.episodes, *rest.episodes)
        extra = {**source.extra, "extends": source_path.name}
    else:
        evaluate_states(states, indices, "eval", out)
        return
    # wall_seconds: the sum over the kept episodes (they ran in different processes or sessions)
    write_result(EvaluationResult(policy=source.policy, task=source.task, states=source.states, episodes=episodes,
                                  wall_seconds=sum(e.wall_seconds for e in episodes), model_path=source.model_path,
                                  extra=extra), out)


def _cell(d: dict[str, Any] | None) -> str:
    if d is None:
        return "not run"
    s = d["summary"]
    return f"{100 * s['rate']:.0f}% [{100 * s['low']:.0f}, {100 * s['high']:.0f}] (n={s['n']})"


def _n_searched(labels: Any) -> int:
    """Executions in a labels file, with those that never reached the knot (only failure states left)."""
    return len({r.execution_id for r in labels.runs} | {f.execution_id for f in labels.all_failures
                                                          if f.execution_id is not None})


def render_report(tasks: list[str], table1: dict[str, dict[str, Any]], table2: dict[str, dict[str, list[Any]]],
                  notes: list[str], *, command: str = "", sources: Sequence[str] = (), revision: str = "") -> str:
    lines = ["# knotlab reproduction of Tables I and II", "",
             "Success rate on the evaluation split with 95% Wilson intervals; the paper's numbers are given "
             "for reference (their library and simulator, not ours). Cells say \"not run\" when nothing was "
             "measured.", "", "## Table I", "",
             "| Policy | " + " | ".join(f"{t} (ours) | {t} (paper)" for t in tasks) + " |",
             "|---|" + "---|---|" * len(tasks)]
    names = {"nn": "Nearest neighbour", "reactive": "Reactive", "reactive_ee": "Reactive, with EE feature",
             "lookahead_w2_d5": "Lookahead (width 2, depth 5)", "lookahead_w3_d3": "Lookahead (width 3, depth 3)"}
    for row, label in names.items():
        cells = []
        for t in tasks:
            cells.append(_cell(table1.get(t, {}).get(row)))
            cells.append(f"{PAPER[t][row]}%")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += _paired_lines(tasks, table1, names)
    lines += ["", "## Table II (reactive, bias + cost; mean over 3 random subsets)", "",
              "| # training executions | " + " | ".join(f"{t} (ours) | {t} (paper)" for t in tasks) + " |",
              "|---|" + "---|---|" * len(tasks)]
    for size in ("40", "80", "all"):
        cells = []
        for t in tasks:
            runs = table2.get(t, {}).get(size)
            if runs:
                rates = [r["summary"]["rate"] for r in runs]
                cells.append(f"{100 * sum(rates) / len(rates):.1f}% ({', '.join(f'{100 * x:.0f}' for x in rates)})")
            else:
                cells.append("not run")
            cells.append(f"{PAPER[t]['n' + size]}%" if size != "all" else f"{PAPER[t]['reactive']}%")
        lines.append(f"| {size} | " + " | ".join(cells) + " |")
    lines += ["", "## Failure causes and cost", ""]
    for t in tasks:
        for row, d in table1.get(t, {}).items():
            actions = d.get("mean_actions_success")
            lines.append(f"- {t} {row}: {d['failure_counts']}; "
                         + (f"{actions:.2f} actions per success, " if actions is not None else "")
                         + f"{d['mean_episode_seconds']:.1f} s per episode; model `{d.get('model_path') or '-'}`")
    lines += ["", "## How this was made", "", f"Git revision {revision}.", ""]
    if command:
        lines += ["```", command, "```", ""]
    lines += [f"- {src}" for src in sources]
    if notes:
        lines += ["", "## Notes", "", *[f"- {n}" for n in notes]]
    return "\n".join(lines) + "\n"


PAIRS = (("reactive", "nn"), ("reactive_ee", "nn"), ("lookahead_w2_d5", "reactive"), ("lookahead_w3_d3", "reactive"))


def _paired_lines(tasks: list[str], table1: dict[str, dict[str, Any]], names: dict[str, str]) -> list[str]:
    """Each claim of the paper as a paired comparison on the same start states (exact McNemar)."""
    from core.benchmark.stats import PairedComparison

    rows = []
    for t in tasks:
        for b, a in PAIRS:
            if b in table1.get(t, {}) and a in table1[t]:
                paired = PairedComparison.from_outcomes([e["success"] for e in table1[t][a]["episodes"]],
                                                        [e["success"] for e in table1[t][b]["episodes"]])
                rows.append(f"| {t} | {names[b]} vs {names[a].lower()} | {paired.b_only} | {paired.a_only} "
                            f"| {paired.p_value:.2g} |")
    if not rows:
        return []
    return ["", "## Paired comparisons (the same start states)", "",
            "States only the first policy solved, only the second solved, and the exact two-sided McNemar "
            "p-value of that split.", "",
            "| task | comparison | only first | only second | p |", "|---|---|---|---|---|", *rows]


def _plots(out_dir: Path, tasks: list[str], table1: dict[str, dict[str, Any]],
           table2: dict[str, dict[str, list[Any]]], n_executions: dict[str, int]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tasks), figsize=(6 * len(tasks), 4), squeeze=False)
    for ax, t in zip(axes[0], tasks, strict=True):
        rows = list(table1.get(t, {}))
        rates = [100 * table1[t][r]["summary"]["rate"] for r in rows]
        err = [[100 * (table1[t][r]["summary"]["rate"] - table1[t][r]["summary"]["low"]) for r in rows],
               [100 * (table1[t][r]["summary"]["high"] - table1[t][r]["summary"]["rate"]) for r in rows]]
        ax.bar(range(len(rows)), rates, yerr=err, capsize=4)
        ax.set_xticks(range(len(rows)), rows, rotation=30, ha="right")
        ax.set_ylim(0, 100)
        ax.set_ylabel("success rate (%)")
        ax.set_title(f"Table I, {t}")
    fig.tight_layout()
    fig.savefig(out_dir / "table1.png", dpi=120)
    plt.close(fig)
    if not any(any(runs) for t in tasks for runs in table2.get(t, {}).values()):
        return  # no Table II measured: no empty plot
    fig, axes = plt.subplots(1, len(tasks), figsize=(6 * len(tasks), 4), squeeze=False)
    for ax, t in zip(axes[0], tasks, strict=True):
        xs, ys = [], []
        for size, runs in table2.get(t, {}).items():
            if not runs:
                continue
            x = n_executions[t] if size == "all" else int(size)
            for r in runs:
                xs.append(x)
                ys.append(100 * r["summary"]["rate"])
        ax.plot(xs, ys, "o")
        ax.set_xlabel("training executions")
        ax.set_ylabel("success rate (%)")
        ax.set_ylim(0, 100)
        ax.set_title(f"Table II, {t}")
    fig.tight_layout()
    fig.savefig(out_dir / "table2.png", dpi=120)
    plt.close(fig)


# ----------------------------------------------------------------------------------------------
# argparse


def _common(p: argparse.ArgumentParser, *, task_required: bool = True) -> None:
    p.add_argument("--task", required=task_required, help="overhand or figure_eight")
    p.add_argument("--library", help="library HDF5 (default: the shipped one of the task)")
    p.add_argument("--runs-dir", default="runs", help="where labels, models and results go (default: runs)")
    p.add_argument("--workers", type=int, help="processes (default: all cores)")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("label", help="label executions automatically with the oracle")
    _common(p)
    p.add_argument("--auto", action="store_true", help="use the simulator-search oracle (required)")
    p.add_argument("--n", type=int, required=True, help="executions to label")
    p.add_argument("--seed", type=int, help="seed of the perturbed starts (default 3000)")
    p.add_argument("--out", help="labels HDF5 (default runs/<task>/labels.h5)")
    p.add_argument("--append", action="store_true", help="add to an existing labels file")
    p.add_argument("--resume", action="store_true",
                   help="continue the same seed's executions in --out (after an interruption, or to a larger --n)")
    p.add_argument("--n-candidates", type=int, default=8)
    p.add_argument("--max-simulations", type=int, help="simulations per execution's search (default: the task's; "
                   "overhand 30, figure_eight 20)")
    p.add_argument("--broaden", metavar="W1,W2",
                   help="narrower search passes first, e.g. 2,4 (iterative broadening; \"\": one pass; default: "
                        "the task's, figure_eight 2,4)")
    p.add_argument("--guide", metavar="MODEL",
                   help="Q-model (knotlab train) whose Q-values order each state's candidates "
                        "(default: registration cost)")
    p.add_argument("--guide-picks", choices=["order", "set"], default="order",
                   help="order: a guide's candidates in its Q order; set: the guide picks them, registration cost "
                        "orders them (with --guide or --bootstrap)")
    p.add_argument("--bootstrap", type=int, metavar="K",
                   help="label in rounds of K executions, each guided by a bias_cost model trained on the "
                        "rounds before (core/learning/oracle_bootstrap.py; 0: no rounds; default: the task's, "
                        "figure_eight 30)")
    p.set_defaults(func=run_label)

    p = subparsers.add_parser("train", help="fit an MMQE Q-function on labels")
    _common(p)
    p.add_argument("--features", default="bias_cost", help="bias_cost, bias_cost_ee, bias_cost_landmarks, all")
    p.add_argument("--C", type=float, default=100.0)
    p.add_argument("--D", type=float, default=1.0)
    p.add_argument("--labels", help="labels HDF5 (default runs/<task>/labels.h5)")
    p.add_argument("--out", help="model JSON (default runs/<task>/models/<features>_C<C>_D<D>.json)")
    p.add_argument("--subset-size", type=int, help="train on a random subset of this many executions")
    p.add_argument("--subset-seed", type=int, default=0)
    p.add_argument("--subset-index", type=int, default=0)
    p.set_defaults(func=run_train)

    p = subparsers.add_parser("eval", help="run a policy on a benchmark split")
    _common(p)
    p.add_argument("--policy", choices=["nn", "reactive", "lookahead"], required=True)
    p.add_argument("--model", help="model JSON (reactive, lookahead)")
    p.add_argument("--width", type=int, default=3)
    p.add_argument("--depth", type=int, default=3)
    p.add_argument("--states", default="eval", help="eval, holdout or seed:S")
    p.add_argument("--n", type=int, help="first N states only")
    p.add_argument("--json", required=True, help="where to write the per-episode results")
    p.set_defaults(func=run_eval)

    p = subparsers.add_parser("tune", help="choose C and D on the holdout split")
    _common(p)
    p.add_argument("--policy", choices=["reactive", "lookahead"], default="reactive")
    p.add_argument("--features", default="bias_cost")
    p.add_argument("--width", type=int, default=3)
    p.add_argument("--depth", type=int, default=3)
    p.add_argument("--C-grid", default="1,10,100,1000")
    p.add_argument("--D-grid", default="1,10,100")
    p.add_argument("--labels")
    p.add_argument("--n", type=int, help="first N holdout states only")
    p.add_argument("--out")
    p.set_defaults(func=run_tune)

    p = subparsers.add_parser("report", help="reproduce Tables I and II (Markdown + PNG)")
    p.add_argument("--task", action="append", help="task(s) (default both)")
    p.add_argument("--library", help="library HDF5 (only with one --task)")
    p.add_argument("--runs-dir", default="runs")
    p.add_argument("--workers", type=int)
    p.add_argument("--labels", help="labels HDF5 (only with one --task)")
    p.add_argument("--n", type=int, help="first N evaluation states only (default all 100)")
    p.add_argument("--rows", nargs="+", default=list(TABLE1), choices=list(TABLE1))
    p.add_argument("--no-table2", dest="table2", action="store_false")
    p.add_argument("--subset-seed", type=int, default=0)
    p.add_argument("--out", default="report")
    p.set_defaults(func=run_report)
