"""The PNG plots of ``knotlab report``: Table I as bars with 95% Wilson intervals, Table II as success
rate against the number of training executions."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def plot_tables(out_dir: Path, tasks: list[str], table1: dict[str, dict[str, Any]],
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
