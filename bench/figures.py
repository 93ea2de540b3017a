"""Pictures of packings: a top view and two side views of the final container."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from core.catalog import Catalog
from core.config import DensepackConfig
from core.geometry import transform_points


def render_packing(
    catalog: Catalog,
    poses: dict[str, np.ndarray],
    config: DensepackConfig,
    path: str | Path,
    title: str = "",
) -> Path:
    """Write a PNG with top (x-y), front (x-z) and side (y-z) views of the objects at `poses`."""
    W, D, H = config.container.inner
    fig, axes = plt.subplots(1, 3, figsize=(13, 5.6), gridspec_kw={"width_ratios": [W, W, D]})
    cmap = plt.get_cmap("tab10")
    views = ((0, 1, "top: x-y"), (0, 2, "front: x-z"), (1, 2, "side: y-z"))
    for ax, (a, b, name) in zip(axes, views, strict=True):
        size = (W, D, config.container.height_limit)
        ax.add_patch(plt.Rectangle((0, 0), size[a] * 1000, size[b] * 1000, fill=False, lw=1.5, color="k"))
        if b == 2:
            ax.axhline(H * 1000, color="0.5", ls="--", lw=0.8)
        for n, (oid, T) in enumerate(poses.items()):
            pts = transform_points(T, catalog[oid].cloud) * 1000
            ax.scatter(pts[:, a], pts[:, b], s=1.5, color=cmap(n % 10), alpha=0.6)
            c = pts.mean(axis=0)
            ax.text(c[a], c[b], oid, fontsize=7, ha="center", va="center")
        ax.set_aspect("equal")
        ax.set_xlim(-10, size[a] * 1000 + 10)
        ax.set_ylim(-10, max(size[b], 0.13 if b == 2 else size[b]) * 1000 + 10)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("xyz"[a] + " (mm)")
        ax.set_ylabel("xyz"[b] + " (mm)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    if not path.suffix:  # matplotlib adds its default format's suffix: say where it wrote
        path = path.with_suffix(".png")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
