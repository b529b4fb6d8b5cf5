"""``knotlab study``: does a label set teach more than nearest neighbour, on states it never saw?

The learning study of issue 22 (docs/design.md §13): for every label set (``--labels NAME=PATH``), every
training size (``--sizes``: executions drawn at random, ``all``) and every feature set, a reactive policy
is trained and evaluated on the *holdout* split (or states drawn with ``seed:S``), never on the
evaluation split the report's tables use, and compared with nearest neighbour on the same states
(exact McNemar). Models and evaluations are cached under ``runs/<task>/study/`` and keyed by content
like the report's (``cli.evaluate.evaluation_key``), so re-running the study evaluates only what changed.
Writes a Markdown table (each row with the commands that reproduce it) and a learning-curve plot.
"""

from __future__ import annotations

import argparse
import json
import shlex
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cli import common
from cli.evaluate import evaluate_to_file, evaluation_key, resolve_states
from cli.main import CliError
from cli.report import cached_evaluation, states_tag, trained_on
from cli.train import train_model_file

if TYPE_CHECKING:
    from core.parallel.executor import Executor


@dataclass(frozen=True)
class StudyRow:
    labels_name: str
    labels_path: Path
    labels_sha256: str
    size: int | None  # executions trained on; None = all
    subset_index: int
    feature_set: str

    def model_name(self, C: float, D: float, subset_seed: int) -> str:
        """Named by the labels' content too: a label set that grew is trained afresh, not refused."""
        subset = "" if self.size is None else f"_n{self.size}_s{subset_seed}_{self.subset_index}"
        return f"{self.labels_name}-{self.labels_sha256[:10]}_" + common.model_file_name(self.feature_set, C, D, subset)


def parse_label_sets(values: list[str] | None, task: str) -> dict[str, Path]:
    """``NAME=PATH`` pairs (``{task}`` in PATH is the task's name); none given: the committed label set
    ``docs/results/<task>/labels.h5``."""
    if not values:
        return {"committed": Path("docs/results") / task / "labels.h5"}
    out: dict[str, Path] = {}
    for value in values:
        name, sep, path = value.replace("{task}", task).partition("=")
        if not sep or not name or not path or not name.replace("_", "").replace("-", "").isalnum():
            raise CliError(f"--labels takes NAME=PATH (NAME of letters, digits, - and _), got {value!r}")
        if not Path(path).is_file():
            raise CliError(f"--labels {name}: no labels file at {path}")
        out[name] = Path(path)
    return out


def parse_sizes(value: str) -> list[int | None]:
    sizes: list[int | None] = []
    for part in value.split(","):
        part = part.strip()
        if part == "all":
            sizes.append(None)
        elif part.isdigit() and int(part) > 0:
            sizes.append(int(part))
        else:
            raise CliError(f"--sizes takes positive integers and 'all', comma-separated, got {part!r}")
    return sizes


def run_study(args: argparse.Namespace) -> int:
    from core.provenance import cpu_level, git_revision

    revision = f"{git_revision()}, CPU {cpu_level()}"  # the code the evaluations start with
    if args.states == "eval":
        raise CliError("the study never uses the evaluation split (the report's tables do): "
                       "--states holdout or seed:S")
    tasks = [common.task_spec(t).name for t in (args.task or ["overhand", "figure_eight"])]
    if args.library and len(tasks) > 1:
        raise CliError("--library needs a single --task")
    from core.learning.features import check_feature_set

    parse_sizes(args.sizes)  # every input checked before anything is computed
    for task in tasks:
        parse_label_sets(args.labels, task)
    for fs in args.features.split(","):
        try:
            check_feature_set(fs)
        except ValueError as error:
            raise CliError(f"--features: {error}") from None
    with common.open_executor(args) as executor:  # one for all evaluations (a Ray starts once)
        sections = [study_task(argparse.Namespace(**{**vars(args), "task": task}), executor) for task in tasks]
    command = "knotlab " + " ".join(shlex.quote(a) for a in getattr(args, "argv", []))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render_study(sections, command=command, revision=revision,
                                C=args.C, D=args.D, margins=args.margins), encoding="utf-8")
    plot_learning_curves(out.with_suffix(".png"), sections)
    print(f"wrote {out} and {out.with_suffix('.png')}")
    return 0


@dataclass
class TaskStudy:
    task: str
    states_name: str
    nn: dict[str, Any]
    rows: list[tuple[StudyRow, dict[str, Any], int, str]]  # row, its evaluation, executions, commands
    notes: list[str]


def study_task(args: argparse.Namespace, executor: Executor) -> TaskStudy:
    """Train and evaluate every row of one task (cached), and nearest neighbour on the same states."""
    from core.learning.labels import read_labels
    from core.learning.training import subsets
    from core.provenance import sha256_file

    task = args.task
    library = common.library_path(args)
    states, indices, states_name = resolve_states(task, args.states, args.n, library)
    study_dir = common.run_dir(args) / "study"
    n = len(states)

    def episodes_path(stem: str) -> Path:
        return study_dir / "eval" / f"{stem}_{states_tag(states_name)}{n}.json"

    def evaluate(kind: str, model: str | None, stem: str) -> dict[str, Any]:
        key = evaluation_key(task, kind, library, model, states_name, width=0, depth=0)
        cached_evaluation(episodes_path(stem), states, indices,
                          partial(evaluate_to_file, task, kind, library, model, width=0, depth=0,
                                  executor=executor), key=key, states_name=states_name)
        return json.loads(episodes_path(stem).read_text())

    study = TaskStudy(task, states_name, evaluate("nn", None, "nn"), [], [])
    for name, path in parse_label_sets(args.labels, task).items():
        labels = read_labels(path).for_task(task)
        labels_sha256 = sha256_file(path)
        n_runs = len(labels.runs)
        for size in parse_sizes(args.sizes):
            if size is not None and size > n_runs:
                study.notes.append(f"{name}: {n_runs} executions reached the knot, size {size} skipped")
                continue
            for i in range(1 if size is None else args.subsets):
                subset = None if size is None else subsets(n_runs, size, n_subsets=i + 1, seed=args.subset_seed)[i]
                for fs in args.features.split(","):
                    row = StudyRow(name, path, labels_sha256, size, i, fs)
                    model_path = study_dir / "models" / row.model_name(args.C, args.D, args.subset_seed)
                    if not trained_on(model_path, labels if subset is None else labels.subset(subset), labels_sha256):
                        train_model_file(task, library, path, fs, args.C, args.D, model_path, subset=subset,
                                         margins=args.margins)
                    result = evaluate("reactive", str(model_path), model_path.stem)
                    study.rows.append((row, result, n_runs if subset is None else len(subset),
                                       _commands(args, row, model_path, episodes_path(model_path.stem))))
    return study


def _commands(args: argparse.Namespace, row: StudyRow, model: Path, episodes: Path) -> str:
    """The two commands that reproduce one row by hand."""
    task = args.task
    train = ["knotlab", "train", "--task", task, "--labels", str(row.labels_path), "--features", row.feature_set,
             "--C", f"{args.C:g}", "--D", f"{args.D:g}", "--margins", args.margins, "--out", str(model)]
    if row.size is not None:
        train += ["--subset-size", str(row.size), "--subset-seed", str(args.subset_seed),
                  "--subset-index", str(row.subset_index)]
    evaluate = ["knotlab", "eval", "--task", task, "--policy", "reactive", "--model", str(model),
                "--states", args.states, "--json", str(episodes)]
    if args.n is not None:
        evaluate += ["--n", str(args.n)]
    return f"`{shlex.join(train)} && {shlex.join(evaluate)}`"


def _successes(result: dict[str, Any]) -> list[bool]:
    return [bool(e["success"]) for e in result["episodes"]]


def render_study(sections: list[TaskStudy], *, command: str, revision: str, C: float, D: float, margins: str) -> str:
    from core.benchmark.stats import PairedComparison

    def rate(d: dict[str, Any]) -> str:
        s = d["summary"]
        return f"{100 * s['rate']:.0f}% [{100 * s['low']:.0f}, {100 * s['high']:.0f}]"

    lines = ["# Learning study", "",
             f"Reactive policies (C {C:g}, D {D:g}, {margins} margins) trained on each label set and evaluated on "
             "start states no label came from, never on the evaluation split. Success survives the pull test "
             "(core/sim/pull.py), with 95% Wilson intervals. \"Only row / only NN\": states only that policy "
             "solved; p: exact two-sided McNemar against nearest neighbour on the same states. Made by `knotlab "
             "study` (cli/study.py); learning curves in the PNG beside this file."]
    for study in sections:
        lines += ["", f"## {study.task}, {study.nn['summary']['n']} `{study.states_name}` states", "",
                  f"Nearest neighbour: {rate(study.nn)}.", "",
                  "| labels | executions | features | success | only row | only NN | p | reproduce |",
                  "|---|---|---|---|---|---|---|---|"]
        for row, result, n_exec, how in study.rows:
            paired = PairedComparison.from_outcomes(_successes(study.nn), _successes(result))
            verdict = "" if paired.p_value <= 0.05 else " (not significant)"
            size = f"{n_exec}" + ("" if row.size is None else f" (subset {row.subset_index})")
            lines.append(f"| {row.labels_name} | {size} | {row.feature_set} | {rate(result)} | {paired.b_only} "
                         f"| {paired.a_only} | {paired.p_value:.2g}{verdict} | {how} |")
        lines += [f"- {n}" for n in study.notes]
    lines += ["", "## How this was made", "", f"Git revision {revision}.", "", "```", command, "```"]
    return "\n".join(lines) + "\n"


def plot_learning_curves(path: Path, sections: list[TaskStudy]) -> None:
    """Success against training executions, one line per (label set, feature set), NN as a band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(sections), figsize=(6 * len(sections), 4), squeeze=False)
    for ax, study in zip(axes[0], sections, strict=True):
        s = study.nn["summary"]
        ax.axhspan(100 * s["low"], 100 * s["high"], color="0.85", label="nearest neighbour (95% interval)")
        ax.axhline(100 * s["rate"], color="0.5")
        curves: dict[str, list[tuple[int, float, float, float]]] = {}
        for row, result, n_exec, _ in study.rows:
            r = result["summary"]
            curves.setdefault(f"{row.labels_name}, {row.feature_set}", []).append(
                (n_exec, 100 * r["rate"], 100 * (r["rate"] - r["low"]), 100 * (r["high"] - r["rate"])))
        for name, points in curves.items():
            points.sort()
            xs, ys, lo, hi = zip(*points, strict=True)
            ax.errorbar(xs, ys, yerr=[lo, hi], marker="o", capsize=3, label=name)
        ax.set_xlabel("training executions")
        ax.set_ylabel("success rate (%)")
        ax.set_ylim(0, 100)
        ax.set_title(f"reactive policy, {study.task}, {study.states_name} states")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("study", help="learning study: label sets and sizes against NN on holdout states")
    common.add_task_list_options(p)
    p.add_argument("--labels", action="append", metavar="NAME=PATH",
                   help="a label set to study (repeat; {task} in PATH is replaced; default: "
                        "committed=docs/results/{task}/labels.h5)")
    p.add_argument("--sizes", default="40,80,all",
                   help="training executions, comma-separated, 'all' (default 40,80,all)")
    p.add_argument("--subsets", type=int, default=1, help="random subsets per size (default 1)")
    p.add_argument("--subset-seed", type=int, default=0)
    p.add_argument("--features", default="bias_cost", help="feature sets, comma-separated (default bias_cost)")
    p.add_argument("--C", type=float, default=100.0)
    p.add_argument("--D", type=float, default=1.0)
    p.add_argument("--margins", choices=["trajectory", "judged"], default="trajectory")
    p.add_argument("--states", default="holdout", help="holdout (default) or seed:S; never eval")
    p.add_argument("--n", type=int, help="first N states only (default all)")
    p.add_argument("--out", default="docs/results/learning.md", help="Markdown (and a .png beside it)")
    p.set_defaults(func=run_study)
