"""Training curves of one or more runs (metrics.csv), overlaid: return, loss, evaluation tons."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

from pitfleet._io import save_png
from pitfleet.errors import ConfigError


def read_metrics(run: Path) -> dict[str, list[tuple[float, float]]]:
    """Columns of a run's metrics.csv as (step, value) pairs (empty cells skipped per column)."""
    path = run / "metrics.csv"
    if not path.is_file():
        raise ConfigError(f"plot: {run} has no metrics.csv; give a run folder written by pitfleet train")
    columns: dict[str, list[tuple[float, float]]] = {}
    try:
        lines = path.read_bytes().decode("utf-8").splitlines(keepends=True)
        if lines and not lines[-1].endswith("\n"):
            lines.pop()  # a row a live (or killed) run is writing: not a row yet
        for line, row in enumerate(csv.DictReader(lines), start=2):
            if None in row or "step" not in row:
                raise ValueError(f"line {line} does not match the header")
            step = float(row["step"])
            for key, value in row.items():
                if key != "step" and value not in ("", None):
                    columns.setdefault(key, []).append((step, float(value)))
    except (ValueError, TypeError, UnicodeDecodeError) as err:
        raise ConfigError(f"plot: {path} is not a pitfleet metrics file ({err}); give a run folder written by "
                          "pitfleet train") from None
    if not columns:
        raise ConfigError(f"plot: {path} has no rows yet; train longer or pick another run")
    return columns


def plot_runs(runs: list[Path], output: Path) -> Path:
    """Write a PNG with return, loss and eval-tons panels, one line per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pitfleet.mine.render import figure_text

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for run in runs:
        metrics = read_metrics(run)
        for ax, key, title in zip(axes, ("return", "loss", "eval_tons"),
                                  ("episode return (training, epsilon-greedy)", "TD loss",
                                   "evaluation tons (greedy, on the run's evaluation grid)"), strict=True):
            points = metrics.get(key, [])
            if points:
                ax.plot([p[0] for p in points], [p[1] for p in points], label=figure_text(run.name),
                        marker="o" if key == "eval_tons" else None, markersize=3)
            ax.set_title(title)
            ax.set_xlabel("env steps")
    axes[1].set_yscale("log")
    axes[0].legend(fontsize=8)
    save_figure(fig, output)
    return output


def save_figure(fig: Any, path: Path) -> Path:
    """Lay out a figure of the learning plots and write it as a PNG atomically (:func:`pitfleet._io.save_png`)."""
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_png(fig, path, dpi=110)

