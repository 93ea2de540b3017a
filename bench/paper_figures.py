"""The paper's figures from stored trials: utilisation and objects-packed bars, and the final packings."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from bench.paper_plan import CONFIGURATIONS, PAPER
from bench.paper_report import ConfigStats
from core.catalog import Catalog
from core.config import DensepackConfig
from core.geometry import transform_points
from core.metrics import inside_container


def config_bars(stats: dict[str, ConfigStats], path: str | Path, *, paper: bool = True) -> Path:
    """Mean utilisation and objects packed per configuration with one-sigma error bars, ours beside
    the paper's (paper Fig. config_bars), as a PNG; `paper` False (trials on a user's catalog): ours alone."""
    return _save(config_bars_figure(stats, paper=paper), path)


def config_bars_figure(stats: dict[str, ConfigStats], *, paper: bool = True) -> Any:
    """The figure of `config_bars`: two panels (utilisation, objects packed), in each a bar
    container of ours, then (with `paper`) one of the paper's, a bar per configuration in
    CONFIGURATIONS order."""
    names = [c.name for c in CONFIGURATIONS if c.name in stats]
    x = np.arange(len(names))
    fig, axes = plt.subplots(1, 2, figsize=(max(8.0, 1.5 * len(names) + 2), 4.2))
    most = max(s.objects_total for s in stats.values())
    panels = (("utilization", "space utilisation (%)", 125.0), ("objects_packed", "objects packed", most + 1.8))
    for ax, (metric, label, top) in zip(axes, panels, strict=True):
        ours = [getattr(stats[n], metric) for n in names]
        shift = 0.2 if paper else 0.0
        ax.bar(x - shift, [m.mean for m in ours], 0.4, yerr=[m.std for m in ours], capsize=3, label="ours (sim)")
        if paper:
            theirs = [PAPER.get(n, {}).get(metric) for n in names]
            ax.bar(
                x + shift,
                [p.mean if p else 0.0 for p in theirs],
                0.4,
                yerr=[(p.std or 0.0) if p else 0.0 for p in theirs],
                capsize=3,
                color="0.75",
                hatch="//",
                label="paper (real)",
            )
        for i, n in enumerate(names):
            top_of_bar = ours[i].mean + ours[i].std
            ax.text(x[i] - shift, top_of_bar, f"{ours[i].mean:.1f}", ha="center", va="bottom", fontsize=7)
            if metric == "objects_packed":
                ax.plot([x[i] - 0.45, x[i] + 0.45], [stats[n].objects_total] * 2, color="k", lw=0.6, ls=":")
        ax.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
        ax.set_ylabel(label)
        ax.set_ylim(0, top)
        ax.legend(fontsize=8, loc="upper center", ncol=2)
        ax.grid(axis="y", lw=0.3)
    fig.suptitle("mean over trials, error bars one standard deviation; dotted: objects in the order", fontsize=9)
    fig.tight_layout()
    return fig


#: inches kept above the grid for the two-line title (8 pt): tight_layout alone set it over the
#: column headings
TITLE_INCHES = 0.45


def packings_grid(
    records: list[dict[str, Any]],
    catalogs: dict[str, Catalog],
    config: DensepackConfig,
    path: str | Path,
) -> Path:
    """Top views of every trial's final packing: a column per configuration, a row per seed. Objects
    not counted are drawn in grey: those that ended outside the container, and those whose own
    placement failed (wherever they ended)."""
    return _save(packings_figure(records, catalogs, config), path)


def packings_figure(records: list[dict[str, Any]], catalogs: dict[str, Catalog], config: DensepackConfig) -> Any:
    """The figure of `packings_grid`."""
    names = [c.name for c in CONFIGURATIONS if any(r["configuration"] == c.name for r in records)]
    names += sorted({r["configuration"] for r in records} - set(names))
    seeds = sorted({r["seed"] for r in records})
    W, D, _ = (1000 * v for v in config.container.inner)
    fig, axes = plt.subplots(
        len(seeds), len(names), figsize=(1.55 * len(names) + 0.4, 2.9 * len(seeds) + 0.6), squeeze=False
    )
    by = {(r["configuration"], r["seed"]): r for r in records}
    for i, seed in enumerate(seeds):
        for j, name in enumerate(names):
            ax = axes[i][j]
            ax.add_patch(plt.Rectangle((0, 0), W, D, fill=False, lw=1.0, color="k"))
            ax.set_xlim(-15, W + 15)
            ax.set_ylim(-15, D + 15)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(name, fontsize=8)
            if j == 0:
                ax.set_ylabel(f"seed {seed}", fontsize=8)
            r = by.get((name, seed))
            if r is None:
                continue
            catalog = catalogs[r["catalog_path"]]
            failed = {p.get("object_id") for p in r["placements"] if p["failure"]}
            for n, (oid, T) in enumerate(r["final_poses"].items()):
                pts = transform_points(np.asarray(T), catalog[oid].cloud)
                counted = oid not in failed and inside_container(pts, config.container)
                colour = object_colour(list(catalog.objects).index(oid)) if counted else "0.6"
                order = np.argsort(pts[:, 2])  # higher points drawn last, as seen from above
                ax.scatter(1000 * pts[order, 0], 1000 * pts[order, 1], s=0.4, color=colour, alpha=0.7, zorder=n)
            s = r["summary"]
            ax.text(
                W / 2,
                -12,
                f"{100 * s['utilization']:.0f} %  {s['objects_packed']}/{s['objects_total']}",
                ha="center",
                va="bottom",
                fontsize=7,
            )
    fig.suptitle("final packings from above\ngrey: not counted (outside, or its placement failed)", fontsize=8)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - TITLE_INCHES / fig.get_figheight()))
    return fig


def object_colour(index: int) -> tuple[float, ...]:
    """The colour of a catalog's `index`-th object: tab10 without its grey (index 7), which read
    as the grey of an object not counted (YCB's eighth object)."""
    palette = [c for i, c in enumerate(plt.get_cmap("tab10").colors) if i != 7]
    return tuple(palette[index % len(palette)])


def _save(fig: Any, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
