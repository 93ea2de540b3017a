"""`densepack bench perception`: the camera pipeline against the simulator's ground truth.

Per object set: calibrate both cameras on the marker (extrinsics error against the true camera
poses), put a few objects in the container, then stage random objects one at a time at random
positions and yaws and perceive: identification (the matched shape is the staged one), pose error
(centroid mm, rotation deg up to the object's symmetries), the container as seen against the
noise-free view of it from the true camera poses (symmetric Chamfer, and the share of its points
stray off that view: mid-air ones the planner would steer round), and the wall seconds of one
perceive step. Medians are checked
against the bars of the perception issue.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from core.catalog import Catalog
from core.config import DensepackConfig
from core.geometry import transform_points
from core.perception.clouds import chamfer, crop_box, depth_to_points, merge_views, voxel_down
from core.perception.errors import PerceptionError
from core.perception.metrics import SYMMETRY_TOLERANCE, mesh_samples, pose_error, symmetries
from robot.episode import stage_object
from robot.perception import CameraPerception, container_box
from robot.sim.rig import sim_cameras
from robot.sim.world import SimWorld, rotation_angle

#: ws (x, y) where the container holds objects during the benchmark
CONTAINER_SPOTS = ((0.04, 0.05), (0.11, 0.15), (0.05, 0.25))
#: (m) a point of the container as seen farther than this (a heightmap cell) from what perfect
#: cameras see there is stray: in mid-air, the planner steers round it as if it were a part
STRAY_DISTANCE = 0.005

BARS = {
    "extrinsics_mm": 3.0,
    "extrinsics_deg": 0.5,
    "identification_rate": 0.95,
    "pose_error_mm": 5.0,
    "pose_error_deg": 5.0,
    "container_chamfer_mm": 3.0,
    "perceive_seconds": 3.0,
}


def _fill_container(world: SimWorld, catalog: Catalog, rng: np.random.Generator) -> None:
    ids = list(catalog.objects)
    for k, (x, y) in enumerate(CONTAINER_SPOTS):
        obj = catalog[ids[rng.integers(len(ids))]]
        T = np.eye(4)
        a = rng.uniform(-np.pi, np.pi)
        T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
        centre = obj.mesh.bounds.mean(axis=0)
        T[:3, 3] = np.r_[x, y, 0.0] - T[:3, :3] @ np.r_[centre[:2], 0.0]
        T[2, 3] = -float(obj.mesh.vertices[:, 2].min()) + 0.001
        world.add_object(f"c{k}:{obj.id}", obj, world.T_base_ws @ T)
    world.step(int(1.0 / world.dt))


def _true_container_view(world: SimWorld, cameras: list, config: DensepackConfig) -> np.ndarray:
    """What perfect cameras at their true poses see of the container's contents (ws)."""
    cloud = merge_views([(c.T_base_cam, depth_to_points(c.true_depth(), c.K)) for c in cameras])
    lo, hi = container_box(config)
    return voxel_down(
        crop_box(transform_points(np.linalg.inv(world.T_base_ws), cloud), lo, hi), config.perception.voxel
    )


def run_perception_bench(
    catalogs: dict[str, Catalog],
    config: DensepackConfig,
    *,
    trials: int = 40,
    seed: int = 0,
    json_path: str | Path | None = None,
    log: Callable[[str], object] = print,
) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    extrinsics, rows = [], []
    per_set = [trials // len(catalogs) + (i < trials % len(catalogs)) for i in range(len(catalogs))]
    for (set_name, catalog), n in zip(catalogs.items(), per_set, strict=True):
        world = SimWorld(config, seed=seed)
        try:
            cameras = sim_cameras(world, config, seed)
            perception = CameraPerception(cameras, catalog, config, world.T_base_ws, seed=seed)
            for name, T in perception.calibrate().items():
                truth = next(c.T_base_cam for c in cameras if c.name == name)
                mm = float(np.linalg.norm(T[:3, 3] - truth[:3, 3]) * 1000)
                deg = float(np.degrees(rotation_angle(T[:3, :3], truth[:3, :3])))
                extrinsics.append({"set": set_name, "camera": name, "mm": mm, "deg": deg})
                log(f"{set_name:<8} calibration {name:<6} {mm:5.2f} mm {deg:5.2f} deg")
            _fill_container(world, catalog, rng)
            truth_view = _true_container_view(world, cameras, config)
            dense = {o.id: mesh_samples(o.mesh) for o in catalog.objects.values()}
            syms = {i: symmetries(p, SYMMETRY_TOLERANCE) for i, p in dense.items()}
            ids = list(catalog.objects)
            for t in range(n):
                obj = catalog[ids[rng.integers(len(ids))]]
                key = f"s{t}:{obj.id}"
                stage_object(world, key, obj, rng)
                row: dict[str, Any] = {"set": set_name, "object": obj.id}
                try:
                    percept = perception.perceive()
                except PerceptionError as err:
                    row.update(identified=None, correct=False, error=str(err))
                else:
                    got = percept.target
                    centroid, angle, add_s = pose_error(
                        got.T_base_obj, world.object_pose(key), dense[obj.id], syms[obj.id]
                    )
                    # what the cameras saw against what perfect cameras see (the filled-in sides
                    # are the planner's completion, not a measurement)
                    assert percept.observed is not None
                    fwd, bwd = chamfer(percept.observed, truth_view)
                    off, _ = cKDTree(truth_view).query(percept.observed)
                    row.update(
                        identified=got.object_id,
                        correct=obj.id in got.same_shape,
                        chamfer_score_mm=got.chamfer * 1000,
                        pose_error_mm=centroid * 1000,
                        pose_error_deg=float(np.degrees(angle)),
                        add_s_mm=add_s * 1000,
                        container_chamfer_mm=(fwd + bwd) / 2 * 1000,
                        container_stray=float(np.mean(off > STRAY_DISTANCE)),
                        perceive_seconds=percept.seconds,
                        timings=percept.timings,
                    )
                rows.append(row)
                log(_format_row(row))
                world.remove_object(key)
        finally:
            world.close()
    summary = summarise(extrinsics, rows)
    for line in summary_lines(summary):
        log(line)
    if json_path is not None:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps({"summary": summary, "extrinsics": extrinsics, "trials": rows}, indent=1))
    return summary


def _format_row(row: dict[str, Any]) -> str:
    head = f"{row['set']:<8} {row['object']:<16}"
    if row.get("identified") is None:
        return f"{head} FAILED  {row['error']}"
    mark = "ok " if row["correct"] else "BAD"
    return (
        f"{head} -> {row['identified']:<16} {mark} chamfer {row['chamfer_score_mm']:4.1f} mm  pose "
        f"{row['pose_error_mm']:4.1f} mm {row['pose_error_deg']:5.1f} deg  C_k {row['container_chamfer_mm']:4.2f} mm"
        f" {row['container_stray']:6.2%} stray"
        f"  {row['perceive_seconds']:4.2f} s"
    )


def summarise(extrinsics: list[dict[str, Any]], rows: list[dict[str, Any]]) -> dict[str, Any]:
    done = [r for r in rows if r.get("identified") is not None]
    correct = [r for r in done if r["correct"]]

    def median(values: list[float]) -> float:
        return float(statistics.median(values)) if values else float("nan")

    return {
        "extrinsics_mm": median([e["mm"] for e in extrinsics]),
        "extrinsics_deg": median([e["deg"] for e in extrinsics]),
        "extrinsics_mm_max": max((e["mm"] for e in extrinsics), default=float("nan")),
        "extrinsics_deg_max": max((e["deg"] for e in extrinsics), default=float("nan")),
        "identification_rate": len(correct) / len(rows) if rows else 0.0,
        "trials": len(rows),
        "pose_error_mm": median([r["pose_error_mm"] for r in correct]),
        "pose_error_deg": median([r["pose_error_deg"] for r in correct]),
        "pose_error_mm_p90": float(np.percentile([r["pose_error_mm"] for r in correct], 90)) if correct else None,
        "container_chamfer_mm": median([r["container_chamfer_mm"] for r in done]),
        "container_stray": median([r["container_stray"] for r in done]),
        "container_stray_max": max((r["container_stray"] for r in done), default=float("nan")),
        "perceive_seconds": median([r["perceive_seconds"] for r in done]),
    }


def summary_lines(s: dict[str, Any]) -> list[str]:
    def verdict(key: str) -> str:
        ok = s[key] >= BARS[key] if key == "identification_rate" else s[key] <= BARS[key]
        return "met" if ok else "MISSED"

    return [
        f"extrinsics      median {s['extrinsics_mm']:.2f} mm {s['extrinsics_deg']:.2f} deg (worst "
        f"{s['extrinsics_mm_max']:.2f} mm {s['extrinsics_deg_max']:.2f} deg)   bar <= 3 mm, 0.5 deg: "
        f"{verdict('extrinsics_mm')}, {verdict('extrinsics_deg')}",
        f"identification  {s['identification_rate']:.1%} of {s['trials']}   bar >= 95 %: "
        f"{verdict('identification_rate')}",
        f"pose error      median {s['pose_error_mm']:.2f} mm {s['pose_error_deg']:.2f} deg   bar <= 5 mm, 5 deg: "
        f"{verdict('pose_error_mm')}, {verdict('pose_error_deg')}",
        f"C_k Chamfer     median {s['container_chamfer_mm']:.2f} mm   bar <= 3 mm: {verdict('container_chamfer_mm')}",
        f"C_k stray       median {s['container_stray']:.2%} of its points over {STRAY_DISTANCE * 1000:.0f} mm from "
        f"the truth (worst {s['container_stray_max']:.2%})",
        f"perceive step   median {s['perceive_seconds']:.2f} s   bar <= 3 s: {verdict('perceive_seconds')}",
    ]
