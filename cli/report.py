"""``knotlab report``: the reproduction of the paper's Tables I and II (Markdown + PNG plots).

Each Table I row is a policy trained with tuned C, D (``knotlab tune``'s files; the paper's values
where there are none) and evaluated on the evaluation split only; Table II trains the reactive policy
on random subsets of the labels. Models and evaluations are cached under ``runs/<task>/`` and reused
(a longer evaluation serves a shorter one and vice versa). The report prints only numbers it
measured (missing cells say "not run").
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cli import common
from cli.evaluate import evaluate_to_file, evaluation_key, resolve_states
from cli.main import CliError
from cli.report_plots import plot_tables
from cli.train import train_model_file

if TYPE_CHECKING:
    from core.parallel.executor import Executor

PAPER = {  # Table I and II of the paper, for side-by-side reference only
    "overhand": {"nn": 70, "reactive": 82, "reactive_ee": 80, "lookahead_w2_d5": 87, "lookahead_w3_d3": 88,
                 "n40": 77.0, "n80": 79.3, "all": 82},
    "figure_eight": {"nn": 54, "reactive": 59, "reactive_ee": 63, "lookahead_w2_d5": 61, "lookahead_w3_d3": 76,
                     "n40": 53.3, "n80": 57.3, "all": 63},  # Table II's "All" row: 63%, not Table I's 59%
}
# Table I rows: name -> (policy kind, feature set, width, depth, D of the paper's tuned values).
TABLE1 = {
    "nn": ("nn", None, 0, 0, None),
    "reactive": ("reactive", "bias_cost", 0, 0, 1.0),
    "reactive_ee": ("reactive", "bias_cost_ee", 0, 0, 1.0),
    "lookahead_w2_d5": ("lookahead", "bias_cost_landmarks", 2, 5, 100.0),
    "lookahead_w3_d3": ("lookahead", "bias_cost_landmarks", 3, 3, 100.0),
}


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
    with common.open_executor(args) as executor:  # one for all evaluations (a Ray starts once)
        return _report(args, executor)


def _report(args: argparse.Namespace, executor: Executor) -> int:
    from core.benchmark.tasks import EVAL_SEED
    from core.learning.labels import read_labels
    from core.learning.training import subsets
    from core.provenance import cpu_level, git_revision, sha256_file

    revision = f"{git_revision()}, CPU {cpu_level()}"  # the code the evaluations start with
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
        task = common.task_spec(task_name).name
        run_dir = common.run_dir(ns)
        library = common.library_path(ns)
        labels_path = common.labels_path(ns)
        if not labels_path.is_file():
            raise CliError(f"no labels at {labels_path}: run `knotlab label --auto --task {task} --n 130` first")
        states, indices, _ = resolve_states(task, "eval", args.n, library)
        n = len(states)
        labels = read_labels(labels_path).for_task(task)
        labels_sha256 = sha256_file(labels_path)
        n_executions[task] = len(labels.runs)
        sources.append(f"{task}: library `{os.path.relpath(library)}`; labels `{labels_path}` "
                       f"({common.labelled_executions(labels)} executions, {len(labels.runs)} of them to the knot, "
                       f"{labels.n_steps} labelled steps, {len(labels.all_failures)} failure states); "
                       f"the first {n} evaluation states (`core/data/{common.task_spec(task).states_file}`, "
                       f"seed {EVAL_SEED})")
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
                model_path = run_dir / "models" / common.model_file_name(fs, C, D)
                if not trained_on(model_path, labels, labels_sha256):
                    train_model_file(task, library, labels_path, fs, C, D, model_path)
                model = str(model_path)
            out = eval_path(run_dir, row, model, n)
            key = evaluation_key(task, kind, library, model, "eval", width=width, depth=depth)
            cached_evaluation(out, states, indices, partial(evaluate_to_file, task, kind, library, model, width=width,
                                                             depth=depth, executor=executor), key=key)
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
                    model_path = run_dir / "models" / common.model_file_name("bias_cost", C, D,
                                                                      f"_n{size}_s{args.subset_seed}_{i}")
                    if not trained_on(model_path, labels.subset(subset), labels_sha256):
                        train_model_file(task, library, labels_path, "bias_cost", C, D, model_path, subset=subset)
                    out = eval_path(run_dir, "reactive", str(model_path), n)
                    key = evaluation_key(task, "reactive", library, str(model_path), "eval", width=0, depth=0)
                    cached_evaluation(out, states, indices, partial(evaluate_to_file, task, "reactive", library,
                                                                     str(model_path), width=0, depth=0,
                                                                     executor=executor), key=key)
                    cells.append(json.loads(out.read_text()))
                table2[task][str(size)] = cells
            if "reactive" in table1[task]:
                table2[task]["all"] = [table1[task]["reactive"]]
    command = "knotlab " + " ".join(shlex.quote(a) for a in getattr(args, "argv", []))
    md = render_report(tasks, table1, table2, notes, command=command, sources=sources,
                       revision=revision)
    (out_dir / "README.md").write_text(md, encoding="utf-8")
    plot_tables(out_dir, tasks, table1, table2, n_executions)
    print(f"wrote {out_dir / 'README.md'} and plots")
    return 0


def trained_on(model_path: Path, labels: Any, labels_sha256: str | None = None) -> bool:
    """Whether the report's cached model exists and was fitted to these labels (by the file's hash and
    their counts). A
    model fitted to other labels (e.g. before the labels were resumed to a larger --n) is an error,
    not silently reused: its evaluations, cached under its name, would be stale too."""
    if not model_path.exists():
        return False
    fitted = json.loads(model_path.read_text(encoding="utf-8"))["provenance"]
    if fitted.get("labels_sha256") not in (None, labels_sha256):
        raise CliError(f"{model_path} was fitted to another labels file (sha256 {fitted['labels_sha256'][:12]}): "
                       f"move {model_path.parent.parent}/models and eval aside to report afresh")
    counts = (len(labels.runs), labels.n_steps, len(labels.all_failures))
    if (fitted.get("n_runs"), fitted.get("n_steps"), fitted.get("n_failure_states")) != counts:
        raise CliError(f"{model_path} was fitted to {fitted.get('n_runs')} executions, the labels now hold "
                       f"{counts[0]}: move {model_path.parent.parent}/models and eval aside to report afresh")
    return True


def eval_path(run_dir: Path, row: str, model: str | None, n: int) -> Path:
    """Where the report keeps a row's evaluation on the first ``n`` evaluation states: keyed by the
    model file too, so that a retuned or retrained model is evaluated afresh."""
    return run_dir / "eval" / (f"{row}_eval{n}.json" if model is None else f"{row}_{Path(model).stem}_eval{n}.json")


def states_tag(states_name: str) -> str:
    """The states' name as it appears in evaluation file names: ``eval``, ``holdout``, ``seed5``."""
    return states_name.replace(":", "")


def cached_evaluation(out: Path, states: list[Any], indices: list[int],
                       evaluate_states: Callable[..., Any], *, key: dict[str, Any], states_name: str = "eval") -> None:
    """Make ``out`` (``<row>_<states>{n}.json``, the first ``n`` states) unless it holds an evaluation with
    this ``key`` (``cli.evaluate.evaluation_key``), from evaluations with the same key where possible:
    episodes are deterministic per state, so the first ``n`` episodes of a longer run are the episodes
    of an ``n``-state run, and a shorter run needs only its remaining states evaluated. A file with
    another key (another model, library, code, CPU, ...) is evaluated afresh, never re-published.
    ``evaluate_states(states, indices, states_name, path)``."""
    from core.benchmark.evaluate import EvaluationResult, read_result, write_result

    def same_key(path: Path) -> bool:
        return bool(read_result(path).extra.get("key") == key)

    if out.exists() and same_key(out):
        return
    n = len(states)
    tag = "_" + states_tag(states_name)
    prefix = out.stem.rsplit(tag, 1)[0] + tag
    sizes = {int(p.stem[len(prefix):]): p for p in out.parent.glob(f"{prefix}*.json")
             if p.stem[len(prefix):].isdigit() and p != out and same_key(p)}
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
        rest = evaluate_states(states[done:], indices[done:], states_name, rest_path)
        rest_path.unlink()
        episodes = (*source.episodes, *rest.episodes)
        extra = {**source.extra, "extends": source_path.name}
    else:
        evaluate_states(states, indices, states_name, out)
        return
    # wall_seconds: the sum over the kept episodes (they ran in different processes or sessions)
    write_result(EvaluationResult(policy=source.policy, task=source.task, states=source.states, episodes=episodes,
                                  wall_seconds=sum(e.wall_seconds for e in episodes), model_path=source.model_path,
                                  extra=extra), out)


def _cell(d: dict[str, Any] | None) -> str:
    """The pulled success rate with its interval, the loose one (the paper's criterion) beside it."""
    if d is None:
        return "not run"
    s = d["summary"]
    cell = f"{100 * s['rate']:.0f}% [{100 * s['low']:.0f}, {100 * s['high']:.0f}] (n={s['n']})"
    if d.get("judged_by", "loose") == "loose":
        return cell + " (loose only)"
    return cell + f"; loose {100 * d['loose_summary']['rate']:.0f}%"


def render_report(tasks: list[str], table1: dict[str, dict[str, Any]], table2: dict[str, dict[str, list[Any]]],
                  notes: list[str], *, command: str = "", sources: Sequence[str] = (), revision: str = "") -> str:
    lines = ["# knotlab reproduction of Tables I and II", "",
             "Success rate on the evaluation split with 95% Wilson intervals: a knot counts when it survives "
             "the pull test (both ends pulled 20 cm apart, the goal under both closures; core/sim/pull.py); "
             "\"loose\" is the paper's criterion (the classifier alone) for comparison. The paper's numbers "
             "are given for reference (their library and simulator, not ours). Cells say \"not run\" when "
             "nothing was measured.", "", "## Table I", "",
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
            cells.append(f"{PAPER[t]['n' + size]}%" if size != "all" else f"{PAPER[t]['all']}%")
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
                verdict = "" if paired.p_value <= 0.05 else " (not significant)"
                rows.append(f"| {t} | {names[b]} vs {names[a].lower()} | {paired.b_only} | {paired.a_only} "
                            f"| {paired.p_value:.2g}{verdict} |")
    if not rows:
        return []
    return ["", "## Paired comparisons (the same start states)", "",
            "States only the first policy solved, only the second solved, and the exact two-sided McNemar "
            "p-value of that split.", "",
            "| task | comparison | only first | only second | p |", "|---|---|---|---|---|", *rows]


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("report", help="reproduce Tables I and II (Markdown + PNG)")
    common.add_task_list_options(p)
    p.add_argument("--labels", help="labels HDF5 (only with one --task)")
    p.add_argument("--n", type=int, help="first N evaluation states only (default all 100)")
    p.add_argument("--rows", nargs="+", default=list(TABLE1), choices=list(TABLE1))
    p.add_argument("--no-table2", dest="table2", action="store_false")
    p.add_argument("--subset-seed", type=int, default=0)
    p.add_argument("--out", default="report")
    p.set_defaults(func=run_report)
