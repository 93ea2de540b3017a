"""The report's PNGs: bars per configuration, and a grid of final packings (a column per
configuration, a row per seed)."""

from __future__ import annotations

import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.container import BarContainer

from bench.paper_figures import config_bars, config_bars_figure, object_colour, packings_figure, packings_grid
from bench.paper_plan import PAPER
from bench.paper_report import all_stats


def _trial(name: str, seed: int, poses: dict[str, np.ndarray]) -> dict:
    return {
        "configuration": name,
        "seed": seed,
        "catalog_path": "core/objects/printed/catalog.yaml",
        "wall_seconds": 50.0,
        "final_poses": {k: T.tolist() for k, T in poses.items()},
        "placements": [{"failure": None}] * 2,
        "summary": {
            "utilization": 0.4 + 0.1 * seed,
            "fill_density": 0.1,
            "objects_packed": 2,
            "objects_total": 7,
            "end_to_end_success": False,
            "planner_seconds": [1.0, 2.0],
        },
    }


def _at(x: float, y: float, z: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def test_grid_has_a_column_per_configuration_and_a_row_per_seed(tmp_path, config, printed):
    catalogs = {"core/objects/printed/catalog.yaml": printed}
    lo = [printed[i].cloud.min(axis=0) for i in ("support", "duck_1")]
    inside = {"support": _at(*(-lo[0][:2] + 0.002), -lo[0][2]), "duck_1": _at(*(-lo[1][:2] + 0.05), -lo[1][2])}
    records = [_trial(n, s, inside) for n in ("Optimized", "HM_High") for s in (0, 1)]
    small = mpimg.imread(packings_grid(records[:1], catalogs, config, tmp_path / "one.png"))
    big = mpimg.imread(packings_grid(records, catalogs, config, tmp_path / "four.png"))
    assert big.shape[0] > 1.7 * small.shape[0] and big.shape[1] > 1.5 * small.shape[1]
    # an object dropped outside the container is drawn grey: fewer coloured pixels than inside
    W = config.container.inner[0]
    overhang = _at(W - 0.03 - lo[1][0], 0.2 - lo[1][1], -lo[1][2])  # over the rim: in view, not counted
    outside = [_trial("Optimized", 0, {**inside, "duck_1": overhang})]
    grey = mpimg.imread(packings_grid(outside, catalogs, config, tmp_path / "out.png"))

    def coloured(img: np.ndarray) -> int:
        rgb = img[..., :3]
        return int(((rgb.max(axis=-1) - rgb.min(axis=-1)) > 0.25).sum())

    assert coloured(grey) < 0.8 * coloured(small)
    # an object whose own placement failed is not counted either, though it ended inside (48 of
    # them were drawn coloured in the published figure, under a caption saying grey: not counted)
    failed = _trial("Optimized", 0, inside)
    failed["placements"] = [
        {"object_id": "support", "failure": None},
        {"object_id": "duck_1", "failure": "post-release disturbance"},
    ]
    greyed = mpimg.imread(packings_grid([failed], catalogs, config, tmp_path / "failed.png"))
    assert coloured(greyed) < 0.8 * coloured(small)


def test_the_grid_title_clears_the_column_headings(config, printed):
    # tight_layout alone set the two-line title over the headings of the middle columns
    catalogs = {"core/objects/printed/catalog.yaml": printed}
    names = ("Optimized", "Random 1", "Random 2", "YCB", "A1 prism", "A2 no push", "A3 no gripper", "HM_Low", "HM_High")
    fig = packings_figure([_trial(n, s, {}) for n in names for s in range(10)], catalogs, config)
    renderer = fig.canvas.get_renderer()
    title = fig._suptitle.get_window_extent(renderer)
    headings = [ax.title.get_window_extent(renderer) for ax in fig.axes if ax.get_title()]
    assert len(headings) == len(names)
    assert all(title.y0 > h.y1 for h in headings)  # wholly above every heading
    plt.close(fig)


def test_bars_have_a_pair_per_configuration(tmp_path):
    # (the picture's shape alone, asserted before, is fixed by its figsize: no bars passed too)
    names = ("Optimized", "A1 prism", "HM_Low")
    records = [_trial(n, s, {}) for n in names for s in (0, 1, 2)]
    records += [{**_trial("HM_Low", 3, {}), "summary": {**_trial("HM_Low", 3, {})["summary"], "objects_packed": 6}}]
    fig = config_bars_figure(all_stats(records))

    def bars(ax) -> list[list[float]]:
        return [[bar.get_height() for bar in c] for c in ax.containers if isinstance(c, BarContainer)]

    utilisation, packed = fig.axes
    for ax in fig.axes:
        assert [t.get_text() for t in ax.get_xticklabels()] == list(names)
        assert [len(b) for b in bars(ax)] == [len(names), len(names)]  # ours, the paper's
    ours, paper = bars(utilisation)
    assert ours == pytest.approx([50.0, 50.0, 55.0])  # means of 40/50/60 %, and 70 % added to HM_Low's
    assert paper == pytest.approx([PAPER[n]["utilization"].mean for n in names])
    assert bars(packed)[0] == pytest.approx([2.0, 2.0, 3.0])
    img = mpimg.imread(config_bars(all_stats(records), tmp_path / "bars.png"))
    assert img.ndim == 3 and img.shape[1] > img.shape[0] > 300


def test_bars_of_a_users_catalog_leave_the_papers_out():
    # its bars stood beside "paper (real)" ones, measured on other objects
    records = [_trial(n, s, {}) for n in ("Optimized", "HM_Low") for s in (0, 1)]
    fig = config_bars_figure(all_stats(records), paper=False)
    for ax in fig.axes:
        (ours,) = [c for c in ax.containers if isinstance(c, BarContainer)]
        assert len(ours) == 2
        assert [t.get_text() for t in ax.get_legend().get_texts()] == ["ours (sim)"]


def test_no_object_is_drawn_in_the_grey_of_one_not_counted():
    # tab10's eighth colour is grey: YCB's eighth object looked not counted
    for index in range(20):
        rgb = np.asarray(object_colour(index)[:3])
        assert rgb.max() - rgb.min() > 0.25, index
