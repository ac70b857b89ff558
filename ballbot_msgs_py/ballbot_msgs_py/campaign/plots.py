"""PNG figures of a campaign (matplotlib, Agg): success rates, clearances, solve times.

``success_rate.png``   success rate per class, one bar per variant.
``clearance.png``      min-clearance histograms, the CBF on against off (by the variant's
                       ``use_cbf`` value; every run in one histogram without that variant).
``solve_time.png``     the distribution of the per-run NMPC solve-time p95, per variant.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def cbf_label(variant: str) -> str:
    """``CBF on`` / ``CBF off`` from a variant name holding ``use_cbf=...`` (else the name)."""
    for part in variant.split(","):
        if part.startswith("use_cbf="):
            return "CBF on" if part.split("=", 1)[1] == "true" else "CBF off"
    return "all runs"


def success_rate_plot(rows: Sequence[Mapping], path: Path) -> None:
    plt = _plt()
    classes = list(dict.fromkeys(r["class"] for r in rows))
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    width = 0.8 / max(len(variants), 1)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(classes) * max(1, len(variants) / 2)), 4))
    for j, variant in enumerate(variants):
        rates = []
        for cls in classes:
            group = [r for r in rows if r["class"] == cls and r["variant"] == variant]
            rates.append(100.0 * sum(bool(r.get("success")) for r in group) / len(group)
                         if group else 0.0)
        ax.bar([i + (j - (len(variants) - 1) / 2) * width for i in range(len(classes))], rates,
               width, label=variant)
    ax.set_xticks(range(len(classes)), classes, rotation=20)
    ax.set_ylabel("success rate [%]")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7)
    ax.set_title("Success (no collision, upright, reached or stopped and held)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def clearance_plot(rows: Sequence[Mapping], path: Path) -> None:
    plt = _plt()
    groups: dict[str, list[float]] = {}
    for r in rows:
        if r.get("min_clearance_m") is not None:
            groups.setdefault(cbf_label(r["variant"]), []).append(float(r["min_clearance_m"]))
    fig, ax = plt.subplots(figsize=(6.5, 4))
    values = [v for g in groups.values() for v in g]
    if values:
        low, high = min(min(values), -0.05), max(values)
        bins = [low + (high - low) * k / 30 for k in range(31)]
        for label, group in sorted(groups.items()):
            ax.hist(group, bins=bins, alpha=0.55, label=f"{label} ({len(group)} runs)")
    ax.axvline(0.0, color="k", lw=1)
    ax.set_xlabel("min clearance [m] (< 0: collision)")
    ax.set_ylabel("runs")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def solve_time_plot(rows: Sequence[Mapping], path: Path) -> None:
    plt = _plt()
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    data = [[float(r["nmpc_solve_p95_ms"]) for r in rows
             if r["variant"] == v and r.get("nmpc_solve_p95_ms") is not None] for v in variants]
    fig, ax = plt.subplots(figsize=(max(5.0, 1.4 * len(variants)), 4))
    shown = [(v, d) for v, d in zip(variants, data) if d]
    if shown:
        ax.boxplot([d for _, d in shown], tick_labels=[v for v, _ in shown])
    ax.set_ylabel("NMPC solve time p95 per run [ms]")
    ax.tick_params(axis="x", labelsize=7, rotation=15)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


PLOTS = (("success_rate.png", success_rate_plot), ("clearance.png", clearance_plot),
         ("solve_time.png", solve_time_plot))


def write_plots(rows: Sequence[Mapping], out_dir: Path) -> list[str]:
    """Write every figure into ``out_dir``; return their file names."""
    names = []
    for name, plot in PLOTS:
        plot(rows, Path(out_dir) / name)
        names.append(name)
    return names
