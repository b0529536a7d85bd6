"""A study's figure: the median of a figure against a parameter, a 10-90 % band over seeds, a line per hue, a panel per col."""

from __future__ import annotations

from pathlib import Path

from fleet.study.summary import SummaryRow


def plot_summary(rows: list[SummaryRow], x: str, y: str, out: Path, hue: str | None = None, col: str | None = None,
                 log_y: bool = False, title: str | None = None) -> Path:
    """Draw `rows` (:func:`fleet.study.summary.summarize`) to `out` (PNG, SVG or PDF by its suffix)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = list(dict.fromkeys(r.col for r in rows)) or [None]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.8 * len(panels) + 1.0, 4.0), squeeze=False, sharey=True)
    numeric = all(isinstance(r.x, (int, float)) and not isinstance(r.x, bool) for r in rows)
    for ax, panel in zip(axes[0], panels):
        mine = [r for r in rows if r.col == panel]
        for line in dict.fromkeys(r.hue for r in mine):
            points = [r for r in mine if r.hue == line]
            xs = [r.x for r in points] if numeric else list(range(len(points)))
            label = f"{hue} = {line}" if hue else None
            drawn = ax.plot(xs, [r.median for r in points], "o-", label=label)
            ax.fill_between(xs, [r.q10 for r in points], [r.q90 for r in points], alpha=0.2, color=drawn[0].get_color())
            if not numeric:
                ax.set_xticks(xs, [str(r.x) for r in points])
        ax.set_xlabel(x)
        if panel is not None:
            ax.set_title(f"{col} = {panel}", fontsize=10)
        if log_y:
            ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        if hue:
            ax.legend(fontsize=8)
    axes[0][0].set_ylabel(f"{y}\n(median, 10-90 % over seeds)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)
