"""`ldd-data stats --plot OUT.png`: the statistics of ``stats.dataset_stats`` as one figure (episode
lengths, episodes and steps per split, the top tokens of each text field), drawn by matplotlib with
the Agg backend (no display). Nothing is read beyond what ``stats`` already read."""
from __future__ import annotations

from pathlib import Path
from typing import Any

MAX_TEXT_PANELS = 6
TOP = 10


def _text_fields(s: dict[str, Any]) -> list[tuple[str, dict]]:
    out = []
    for scope, prefix in (("fields", ""), ("episode_fields", "episode ")):
        for name, f in s.get(scope, {}).items():
            if f.get("type") == "text" and f.get("top_tokens"):
                out.append((prefix + name, f))
    return out[:MAX_TEXT_PANELS]


def plot_stats(s: dict[str, Any], out: str | Path, dpi: int = 100) -> Path:
    """Draw the figure into ``out`` (.png or .svg; written under a temporary name, then renamed)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(out)
    if path.suffix.lower() not in (".png", ".svg"):
        raise ValueError(f"{path}: --plot writes a .png or .svg file")
    texts = _text_fields(s)
    rows = 1 + (len(texts) + 1) // 2
    fig, axes = plt.subplots(rows, 2, figsize=(11, 3.4 * rows), dpi=dpi, squeeze=False, layout="constrained")
    fig.suptitle(f"{s['name']}: {s['episodes']} episode{'s' if s['episodes'] != 1 else ''}, "
                 f"{s['steps']} step{'s' if s['steps'] != 1 else ''}", fontsize=12)
    ax = axes[0, 0]
    hist = s["episode_length"].get("histogram", [])
    if hist:
        left = [h["from"] for h in hist]
        width = [h["to"] - h["from"] for h in hist]
        ax.bar(left, [h["episodes"] for h in hist], width=width, align="edge", color="C0", edgecolor="white")
        if hist[-1]["to"] > 10 * left[0]:  # log bins read as equal widths on a log axis
            ax.set_xscale("log")
        ax.set_xlim(left[0], hist[-1]["to"])
        el = s["episode_length"]
        ax.axvline(el["median"], color="C3", lw=1, ls="--", label=f"median {el['median']:.0f}")
        ax.legend(fontsize=8)
    ax.set_title("episode length (steps)", fontsize=10)
    ax.set_xlabel(f"steps{' (log scale)' if ax.get_xscale() == 'log' else ''}")
    ax.set_ylabel("episodes")
    ax = axes[0, 1]
    splits = sorted(s["splits"].items())
    if splits:
        names = [k for k, _ in splits]
        bars = ax.bar(names, [v["episodes"] for _, v in splits], color="C2")
        for b, (_, v) in zip(bars, splits):
            ax.annotate(f"{v['steps']:,} steps", (b.get_x() + b.get_width() / 2, b.get_height()),
                        ha="center", va="bottom", fontsize=8)
    ax.set_title("episodes per split", fontsize=10)
    ax.set_ylabel("episodes")
    for k, (name, f) in enumerate(texts):
        ax = axes[1 + k // 2, k % 2]
        top = f["top_tokens"][:TOP][::-1]
        ax.barh([t for t, _ in top], [c for _, c in top], color="C1")
        ax.set_title(f"{name}: top tokens ({f['tokens']:,} tokens, vocabulary {f['vocab_size']:,})",
                     fontsize=10)
        ax.tick_params(axis="y", labelsize=8)
    for k in range(len(texts), 2 * (rows - 1)):
        axes[1 + k // 2, k % 2].axis("off")
    tmp = path.with_name(f".tmp-{path.name}")
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fig.savefig(tmp, format=path.suffix[1:].lower(), dpi=dpi)
    finally:
        plt.close(fig)
    tmp.replace(path)
    return path
