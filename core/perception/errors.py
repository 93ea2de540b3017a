"""What perception can fail with; each names what it could not do and why."""

from __future__ import annotations


class PerceptionError(RuntimeError):
    """Perception could not produce what was asked."""


class CalibrationError(PerceptionError):
    """A camera's extrinsics could not be estimated (the marker not visible, a degenerate solve)."""

    def __init__(self, camera: str, reason: str) -> None:
        super().__init__(f"calibration of camera {camera!r} failed: {reason}")
        self.camera = camera


class CameraMoved(CalibrationError):
    """A calibrated camera no longer sees the table where calibration saw it: it was knocked on
    its mount, and its extrinsics are wrong until it is calibrated again."""

    def __init__(self, camera: str, reason: str) -> None:
        PerceptionError.__init__(self, f"camera {camera!r} has moved since it was calibrated: {reason}")
        self.camera = camera


class NoObjectFound(PerceptionError):
    """Nothing object-sized in the staging area."""


class StagingCrowded(PerceptionError):
    """More than one object in the staging area (two parts put down, or one left after a failed
    pick): which is meant cannot be told, and the largest is not necessarily it.

    sizes: points of each object's cluster, largest first; centres: each one's (x, y) in base,
    metres."""

    def __init__(self, sizes: list[int], centres: list[tuple[float, float]]) -> None:
        where = "; ".join(
            f"{n} points at base x {x * 1000:.0f}, y {y * 1000:.0f} mm"
            for n, (x, y) in zip(sizes, centres, strict=True)
        )
        super().__init__(f"{len(sizes)} objects in the staging area ({where}): leave one object in the staging area")
        self.sizes = sizes
        self.centres = centres


class ObjectsTouching(StagingCrowded):
    """The staged object matches no catalog shape and spans more than the one that matches it
    best: two parts set down touching, which DBSCAN cannot part (two L-shapes side by side matched
    the support at 11 mm: "unrecognised object", and the order's part was recorded failed), or a
    part not in the catalog. Either way nothing is recorded: the operator clears it.

    extent, best_extent: the object's and its best match's span (the largest distance between
    two of their points), metres."""

    def __init__(
        self, points: int, centre: tuple[float, float], extent: float, best_id: str, best_extent: float
    ) -> None:
        x, y = centre
        PerceptionError.__init__(
            self,
            f"the object in the staging area at base x {x * 1000:.0f}, y {y * 1000:.0f} mm matches no catalog "
            f"object and spans {extent * 1000:.0f} mm, more than its best match {best_id!r} does "
            f"({best_extent * 1000:.0f} mm, perception.touching_margin): two objects touching, or one not in the "
            "catalog; set them apart or take away what is not in the catalog, and leave one object in the "
            "staging area",
        )
        self.sizes, self.centres = [points], [centre]
        self.extent, self.best_id, self.best_extent = extent, best_id, best_extent


class ObjectOutOfView(PerceptionError):
    """The staged object reaches the edge of every camera's image: part of it is not seen, and
    what is seen may match another shape better than its own (a vase cut off at the top of the
    only camera's image matched a duck at 2.9 mm, under the 4 mm threshold)."""

    def __init__(self, cameras: list[str]) -> None:
        names = ", ".join(repr(c) for c in cameras)
        super().__init__(
            f"the staged object reaches the edge of the image of camera {names}: part of it is out of view; "
            "set it down nearer the middle of the staging area, or aim a camera to see all of the staging area"
        )
        self.cameras = cameras


class ObjectNotLocated(PerceptionError):
    """No registration of a released object agrees with a fresh view near where it was let go:
    too little of it shows, or it is not there (it bounced or rolled away)."""

    def __init__(self, object_id: str, ws_position: tuple[float, float, float]) -> None:
        mm = ", ".join(f"{v * 1000:.0f}" for v in ws_position)
        super().__init__(
            f"the cameras do not find {object_id!r} near where it was let go (ws {mm} mm): "
            "too little of it shows, or it moved away"
        )
        self.object_id = object_id


class UnrecognisedObject(PerceptionError):
    """The staged object matches no catalog object well enough."""

    def __init__(self, best_id: str, chamfer: float, threshold: float) -> None:
        super().__init__(
            f"unrecognised object: best match {best_id!r} at Chamfer {chamfer * 1000:.1f} mm "
            f"(threshold {threshold * 1000:.1f} mm, perception.unrecognised_chamfer)"
        )
        self.best_id = best_id
        self.chamfer = chamfer
