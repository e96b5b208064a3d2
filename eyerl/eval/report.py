"""Evaluation results as files: results.json, a Markdown table, PNG plots. Written atomically."""

from __future__ import annotations

import json
import math
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from eyerl.io import atomic_path, write_bytes


def markdown_table(results: Mapping[str, Mapping[str, float]]) -> str:
    """Rows = methods, columns = metrics (mean, with ± std where a "<metric>_std" exists)."""
    methods = list(results)
    metrics = sorted({k for m in methods for k in results[m] if not k.endswith("_std")})
    lines = ["| method | " + " | ".join(metrics) + " |", "|---|" + "---:|" * len(metrics)]
    for m in methods:
        cells = []
        for k in metrics:
            v = results[m].get(k, float("nan"))
            std = results[m].get(f"{k}_std")
            cell = "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"
            if std is not None and not math.isnan(std):
                cell += f" ± {std:.3f}"
            cells.append(cell)
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def aggregate_seeds(runs: Sequence[Mapping[str, float]]) -> dict[str, float]:
    """Per metric, the mean over seeds and ``<metric>_std`` (population std, 0 for one seed).

    NaN entries (e.g. a mean time-to-find in a seed that found nothing) are left out; a metric
    that is NaN in every seed stays NaN.
    """
    row: dict[str, float] = {}
    for key in runs[0]:
        values = [float(r[key]) for r in runs if not math.isnan(float(r[key]))]
        row[key] = statistics.fmean(values) if values else float("nan")
        row[f"{key}_std"] = (
            statistics.pstdev(values) if len(values) > 1 else 0.0 if values else float("nan")
        )
    return row


def _nan_to_none(obj):
    if isinstance(obj, float) and math.isnan(obj):
        return None
    if isinstance(obj, Mapping):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_nan_to_none(v) for v in obj]
    return obj


def write_results(
    out_dir: str | Path, results: Mapping[str, Mapping[str, float]], extra: Mapping | None = None
) -> Path:
    """DIR/results.json (the methods' metrics, plus ``extra`` under "meta") and DIR/results.md.

    An undefined metric (NaN, e.g. the mean steps to find when nothing was found) is written as
    JSON ``null``, so the file stays standard JSON."""
    out = Path(out_dir)
    payload = {**{k: dict(v) for k, v in results.items()}, "meta": dict(extra or {})}
    text = json.dumps(_nan_to_none(payload), indent=2, allow_nan=False)
    write_bytes(out / "results.json", text.encode())
    write_bytes(out / "results.md", markdown_table(results).encode())
    return out / "results.json"


def set_tables_markdown(tables: Mapping[str, Mapping[str, Mapping[str, float]]]) -> str:
    """One Markdown table per scene set, each under a heading with the set's name."""
    return "\n".join(f"### {name}\n\n{markdown_table(table)}" for name, table in tables.items())


def write_set_results(
    out_dir: str | Path,
    tables: Mapping[str, Mapping[str, Mapping[str, float]]],
    extra: Mapping | None = None,
) -> Path:
    """DIR/results.json ({set: {method: metrics}}, plus ``extra`` under "meta") and
    DIR/results.md (a table per set); NaN is written as ``null``."""
    out = Path(out_dir)
    payload = {
        **{s: {m: dict(v) for m, v in t.items()} for s, t in tables.items()},
        "meta": dict(extra or {}),
    }
    text = json.dumps(_nan_to_none(payload), indent=2, allow_nan=False)
    write_bytes(out / "results.json", text.encode())
    write_bytes(out / "results.md", set_tables_markdown(tables).encode())
    return out / "results.json"


def plot_grid(
    path: str | Path, values: np.ndarray, row_labels: list[str], col_labels: list[str], title: str
) -> Path:
    """A heat map (e.g. exact match per scene-search grid cell) saved as PNG."""
    fig, ax = plt.subplots(figsize=(1.2 * len(col_labels) + 1, 1.0 * len(row_labels) + 1))
    im = ax.imshow(values, vmin=0, vmax=1, cmap="viridis")
    ax.set_xticks(range(len(col_labels)), col_labels)
    ax.set_yticks(range(len(row_labels)), row_labels)
    for (i, j), v in np.ndenumerate(values):
        ax.text(j, i, f"{v:.2f}", ha="center", va="center", color="w" if v < 0.6 else "k")
    ax.set_title(title)
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_curves(
    path: str | Path,
    x: np.ndarray,
    curves: Mapping[str, np.ndarray],
    *,
    xlabel: str,
    ylabel: str,
    title: str,
) -> Path:
    """Line plot of named curves over a shared x axis (e.g. success rate by step), as PNG."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, y in curves.items():
        ax.plot(x, y, "-o", ms=3, label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_gaze_path(
    path: str | Path,
    panorama: np.ndarray,
    gaze: np.ndarray,
    targets: np.ndarray,
    title: str,
    target_label: str = "targets (S order)",
) -> Path:
    """The gaze path (azimuth, elevation in rad) over the equirect panorama (H, W, 3) uint8."""
    h, w = panorama.shape[:2]

    def to_px(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return w * (0.5 - a[:, 0] / (2 * np.pi)) - 0.5, h * (0.5 - a[:, 1] / np.pi) - 0.5

    fig, ax = plt.subplots(figsize=(10, 5))
    ax.imshow(panorama)
    u, v = to_px(gaze)
    jumps = np.abs(np.diff(u)) > w / 2  # do not draw lines across the seam
    u_plot, v_plot = u.copy(), v.copy()
    u_plot[1:][jumps] = np.nan
    ax.plot(u_plot, v_plot, "-", color="yellow", lw=1, alpha=0.8, label="gaze")
    tu, tv = to_px(targets)
    ax.plot(tu, tv, "o", mfc="none", mec="red", ms=10, label=target_label)
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.axis("off")
    ax.legend(loc="lower right")
    ax.set_title(title)
    fig.tight_layout()
    return save_figure(fig, path)


def save_figure(fig, path: str | Path) -> Path:
    """Write a matplotlib figure as a PNG atomically, then close it."""
    path = Path(path)
    try:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=100)
    finally:
        plt.close(fig)
    return path
