"""``knotlab eval`` (a policy on a benchmark split, per-episode results as JSON) and ``knotlab tune``
(C and D chosen on the holdout split only: it never reads the evaluation split)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cli import common
from cli.main import CliError
from cli.train import train_model_file

if TYPE_CHECKING:
    from core.parallel.executor import Executor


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


def evaluation_key(task: str, kind: str, library_path: str, model_path: str | None, states_name: str, *,
                   width: int, depth: int) -> dict[str, Any]:
    """What an evaluation's episodes are a function of, by content: the policy (kind, search shape and the
    model's bytes, whose provenance names its labels by hash), the library's bytes, the states (the
    shipped set's bytes, or ``seed:S`` drawn from that library), core/'s code and the CPU level (results
    are bit-exact only on one machine). The report reuses a cached evaluation only with an equal key."""
    from core.benchmark.tasks import get_task
    from core.datasets import data_path
    from core.provenance import code_digest, cpu_level, sha256_file

    if states_name in ("eval", "holdout"):
        states = f"{states_name}@{sha256_file(data_path(get_task(task).states_file))}"
    else:
        states = states_name
    return {"task": task, "policy": kind, "width": width if kind == "lookahead" else None,
            "depth": depth if kind == "lookahead" else None,
            "model_sha256": sha256_file(model_path) if model_path else None,
            "library_sha256": sha256_file(library_path), "states": states, "code_sha256": code_digest(),
            "cpu": cpu_level()}


def evaluate_to_file(task: str, kind: str, library_path: str, model_path: str | None, states: list[Any],
                     indices: list[int], states_name: str, out: Path, *, width: int, depth: int,
                     executor: Executor) -> Any:
    """Evaluate a policy (``kind``; ``model_path`` unless nn) from ``states`` on ``executor``; write the
    results, with their ``evaluation_key`` and the git revision, to ``out``."""
    import dataclasses

    from core.benchmark.evaluate import EpisodeConfig, PolicySpec, evaluate, write_result
    from core.provenance import git_revision

    model_json = None
    if kind != "nn":
        if model_path is None:
            raise CliError(f"policy {kind} needs --model")
        if not Path(model_path).is_file():
            raise CliError(f"no model file at {model_path}")
        model_json = Path(model_path).read_text(encoding="utf-8")
    # keyed by the code and files as they are when the episodes start (edits during a run must not relabel it)
    key = evaluation_key(task, kind, library_path, model_path, states_name, width=width, depth=depth)
    revision = git_revision()
    spec = PolicySpec(kind, library_path, model_json, width=width, depth=depth)  # type: ignore[arg-type]
    bar = common.progress_bar(len(states), f"{spec.label} {task} {states_name}", "episode")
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
    result = dataclasses.replace(result, extra={**result.extra, "key": key, "git_revision": revision})
    out.parent.mkdir(parents=True, exist_ok=True)
    write_result(result, out)
    print(f"{spec.label} on {task} {states_name} ({len(states)} episodes): {result.summary} "
          f"(loose knots, the paper's criterion: {result.loose_summary}); failures {result.failure_counts()}; "
          f"{result.wall_seconds:.0f} s wall -> {out}")
    return result


def run_eval(args: argparse.Namespace) -> int:
    task = common.task_spec(args.task).name
    library = common.library_path(args)
    states, indices, name = resolve_states(task, args.states, args.n, library)
    with common.open_executor(args) as executor:
        evaluate_to_file(task, args.policy, library, args.model, states, indices, name, Path(args.json),
                         width=args.width, depth=args.depth, executor=executor)
    return 0


def _grid(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise CliError(f"bad grid {text!r}: comma-separated numbers expected") from None


def _tune_grid(args: argparse.Namespace, task: str, library: str, states: list[Any], indices: list[int],
               executor: Executor) -> list[dict[str, Any]]:
    rows = []
    for C in _grid(args.C_grid):
        for D in _grid(args.D_grid):
            model = common.run_dir(args) / "models" / common.model_file_name(args.features, C, D)
            if not model.exists():
                train_model_file(task, library, common.labels_path(args), args.features, C, D, model, quiet=True)
            label = args.policy if args.policy != "lookahead" else f"lookahead_w{args.width}_d{args.depth}"
            out = common.run_dir(args) / "tune" / f"{label}_{model.stem}_holdout{len(states)}.json"
            result = evaluate_to_file(task, args.policy, library, str(model), states, indices, "holdout", out,
                                      width=args.width, depth=args.depth, executor=executor)
            rows.append({"C": C, "D": D, "model": str(model), "result": str(out), **result.summary.to_dict()})
    return rows


def run_tune(args: argparse.Namespace) -> int:
    task = common.task_spec(args.task).name
    library = common.library_path(args)
    states, indices, _ = resolve_states(task, "holdout", args.n, library)  # never the evaluation split
    with common.open_executor(args) as executor:
        rows = _tune_grid(args, task, library, states, indices, executor)
    best = max(rows, key=lambda r: (r["rate"], -abs(r["C"] - 100), -r["D"]))  # ties: near paper's C, smaller D
    label = args.policy if args.policy != "lookahead" else f"lookahead_w{args.width}_d{args.depth}"
    out = Path(args.out) if args.out else common.run_dir(args) / f"tune_{label}_{args.features}.json"
    out.write_text(json.dumps({"task": task, "policy": args.policy, "features": args.features, "width": args.width,
                               "depth": args.depth, "states": "holdout", "n": len(states), "grid": rows,
                               "best": best}, indent=1) + "\n")
    for r in rows:
        print(f"C={r['C']:g} D={r['D']:g}: {100 * r['rate']:.1f}% [{100 * r['low']:.1f}, {100 * r['high']:.1f}]")
    print(f"best on holdout: C={best['C']:g}, D={best['D']:g} -> {out}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("eval", help="run a policy on a benchmark split")
    common.add_options(p)
    p.add_argument("--policy", choices=["nn", "reactive", "lookahead"], required=True)
    p.add_argument("--model", help="model JSON (reactive, lookahead)")
    p.add_argument("--width", type=int, default=3)
    p.add_argument("--depth", type=int, default=3)
    p.add_argument("--states", default="eval", help="eval, holdout or seed:S")
    p.add_argument("--n", type=int, help="first N states only")
    p.add_argument("--json", required=True, help="where to write the per-episode results")
    common.add_executor_options(p)
    p.set_defaults(func=run_eval)

    p = subparsers.add_parser("tune", help="choose C and D on the holdout split")
    common.add_options(p)
    p.add_argument("--policy", choices=["reactive", "lookahead"], default="reactive")
    p.add_argument("--features", default="bias_cost")
    p.add_argument("--width", type=int, default=3)
    p.add_argument("--depth", type=int, default=3)
    p.add_argument("--C-grid", default="1,10,100,1000")
    p.add_argument("--D-grid", default="1,10,100")
    p.add_argument("--labels")
    p.add_argument("--n", type=int, help="first N holdout states only")
    p.add_argument("--out")
    common.add_executor_options(p)
    p.set_defaults(func=run_tune)
