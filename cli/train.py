"""``knotlab train``: an MMQE Q-function fitted on a labels file, saved as a ``QModel`` JSON (default
``runs/<task>/models/<features>_C<C>_D<D>.json``)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from cli import common
from cli.main import CliError


def train_model_file(task: str, library_path: str, labels_path: Path, feature_set: str, C: float, D: float,
                     out: Path, *, subset: list[int] | None = None, quiet: bool = False,
                     margins: str = "trajectory") -> Path:
    """Fit on the labels of ``task`` in ``labels_path`` (``subset``: of their executions) and save to ``out``."""
    from core.demos.library import read_library
    from core.learning.features import replay_rate_starts
    from core.learning.labels import read_label_attrs, read_labels
    from core.learning.replay_rates import SHIPPED_FILE, ReplayRatesUnavailable
    from core.learning.training import TrainConfig, train_model
    from core.provenance import sha256_file

    if not labels_path.is_file():
        raise CliError(f"no labels at {labels_path} (run `knotlab label --auto --task {task} --n N` first)")
    # labels name segments, and a rebuilt library reuses the names: labels say which library they came from
    made_on, library_sha = str(read_label_attrs(labels_path).get("library_sha256", "")), sha256_file(library_path)
    if made_on and made_on != library_sha:
        raise CliError(f"{labels_path} was labelled on the library with sha256 {made_on[:10]}..., not "
                       f"{library_path} ({library_sha[:10]}...): train with that library, or relabel")
    labels = read_labels(labels_path).for_task(task)
    if subset is not None:
        labels = labels.subset(subset)
    if not labels.runs:
        raise CliError(f"{labels_path} holds no labelled {task} executions")
    library = read_library(library_path)
    try:
        config = TrainConfig(feature_set=feature_set, C=C, D=D, margins=margins)  # type: ignore[arg-type]
    except ValueError as error:
        raise CliError(str(error)) from None
    n_states = labels.n_steps + len(labels.all_failures)
    bar = None if quiet else common.progress_bar(n_states, f"features {feature_set}", "state")
    last = [0]

    def progress(done: int, total: int) -> None:
        if bar is not None:
            bar.update(done - last[0])
            last[0] = done

    t0 = time.perf_counter()
    try:
        model = train_model(library, labels, config, task=task, progress=progress,
                            provenance={"labels": str(labels_path), "labels_sha256": sha256_file(labels_path),
                                        "library": library_path, "library_sha256": library_sha,
                                        "subset": subset})
    except ReplayRatesUnavailable as error:
        starts = replay_rate_starts(feature_set) or "own"  # only rate feature sets raise this
        raise CliError(f"{feature_set} needs the library's replay rates ({error}); make them with `knotlab "
                       f"library replay-rates --task {task} --starts {starts} --out "
                       f"core/data/{SHIPPED_FILE[starts].format(task=task)}`") from None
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
    task = common.task_spec(args.task).name
    subset = None
    suffix = ""
    if args.subset_size is not None:
        from core.learning.labels import read_labels
        from core.learning.training import subsets

        n_runs = len(read_labels(common.labels_path(args)).for_task(task).runs)
        subset = subsets(n_runs, args.subset_size, n_subsets=args.subset_index + 1, seed=args.subset_seed)[
            args.subset_index]
        suffix = f"_n{args.subset_size}_s{args.subset_seed}_{args.subset_index}"
    default_out = common.run_dir(args) / "models" / common.model_file_name(args.features, args.C, args.D, suffix)
    out = Path(args.out) if args.out else default_out
    train_model_file(task, common.library_path(args), common.labels_path(args), args.features, args.C, args.D, out,
                     subset=subset, margins=args.margins)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("train", help="fit an MMQE Q-function on labels")
    common.add_options(p)
    p.add_argument("--features", default="bias_cost",
                   help="bias_cost, bias_cost_components, bias_cost_ee, bias_cost_landmarks, "
                        "bias_cost_action_landmarks (landmarks per action), "
                        "bias_cost_replay (the library's replay rates), "
                        "bias_cost_cross_start (its cross-start replay rates), all")
    p.add_argument("--C", type=float, default=100.0)
    p.add_argument("--D", type=float, default=1.0)
    p.add_argument("--labels", help="labels HDF5 (default runs/<task>/labels.h5)")
    p.add_argument("--margins", choices=["trajectory", "judged"], default="trajectory",
                   help="trajectory: the paper's structured margin; judged: also the expert's verdicts on the "
                        "candidates it simulated (core/learning/training.py)")
    p.add_argument("--out", help="model JSON (default runs/<task>/models/<features>_C<C>_D<D>.json)")
    p.add_argument("--subset-size", type=int, help="train on a random subset of this many executions")
    p.add_argument("--subset-seed", type=int, default=0)
    p.add_argument("--subset-index", type=int, default=0)
    p.set_defaults(func=run_train)
