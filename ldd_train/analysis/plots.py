"""Learning-curve figures: one line per method (the IQM over its seeds), a shaded 95% interval (the
pointwise stratified bootstrap of ``aggregate.iqm_band``), saved as PNG and SVG side by side.
matplotlib with the Agg backend: no display is needed, and none is opened."""
from __future__ import annotations

from pathlib import Path

import numpy as np

# the paper's names for the RL methods, in its order; other groups follow in name order
ORDER = ["rl", "ldd", "ldd-no-init", "ldd-no-distill", "reward", "inverse", "vae"]
PAPER = {"rl": "RL", "ldd": "LDD", "ldd-no-init": "LDD-init", "ldd-no-distill": "LDD-distill",
         "reward": "reward shaping", "inverse": "inverse dynamics", "vae": "VAE"}


def ordered(groups) -> list[str]:
    return sorted(groups, key=lambda g: (ORDER.index(g) if g in ORDER else len(ORDER), g))


def pyplot():
    """matplotlib's pyplot on the Agg backend (set before pyplot is first imported)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig, stem: Path, dpi: int = 100) -> list[Path]:
    """``stem``.png and ``stem``.svg, each written to a temporary name and renamed (atomic)."""
    out = []
    for ext in ("png", "svg"):
        path = stem.with_suffix(f".{ext}")
        tmp = path.with_name(f".{path.name}.tmp")
        fig.savefig(tmp, format=ext, dpi=dpi)
        tmp.replace(path)
        out.append(path)
    return out


def curve_figure(series: dict[str, dict], title: str, xlabel: str, ylabel: str, stem: Path,
                 reference: dict[str, np.ndarray] | None = None, size=(6.4, 4.0),
                 dpi: int = 100) -> list[Path]:
    """``series[group] = {"x", "iqm", "low", "high", "runs"}`` drawn as lines with shaded intervals;
    ``reference`` an optional dashed line (copying, for dynamics accuracy) with its own x and y."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=size, dpi=dpi, layout="constrained")
    for i, g in enumerate(ordered(series)):
        s = series[g]
        colour = f"C{i % 10}"
        name = PAPER.get(g, g)
        ax.plot(s["x"], s["iqm"], color=colour, lw=1.8, marker="o" if len(s["x"]) < 12 else None, ms=3,
                label=f"{name} ({s['runs']} seed{'s' if s['runs'] != 1 else ''})")
        ax.fill_between(s["x"], s["low"], s["high"], color=colour, alpha=0.2, lw=0)
    if reference is not None:
        ax.plot(reference["x"], reference["y"], color="0.4", ls="--", lw=1.2, label=reference["label"])
    ax.set_title(title, fontsize=11)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    try:
        return save_figure(fig, stem, dpi=dpi)
    finally:
        plt.close(fig)
