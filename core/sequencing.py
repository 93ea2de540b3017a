"""Packing order: the largest-first rule s_k = max(dim) * V_AABB (paper Eq. sequencing)."""

from __future__ import annotations

from core.catalog import CatalogObject

#: the paper's fixed test sequences (Table sequences), as ids of the shipped object sets
SEQUENCES: dict[str, tuple[str, ...]] = {
    "optimized": ("support", "duck_1", "duck_2", "vase_1", "vase_2", "l_1", "l_2"),
    "random1": ("vase_1", "l_1", "vase_2", "l_2", "duck_1", "duck_2", "support"),
    "random2": ("duck_1", "vase_1", "l_1", "support", "l_2", "vase_2", "duck_2"),
    "ycb": (
        "mug",
        "tomato_soup_can",
        "banana",
        "potted_meat_can",
        "pudding_box",
        "gelatin_box",
        "pear",
        "orange",
    ),
}


def sequencing_score(obj: CatalogObject) -> float:
    """s_k = max(dim(P_k)) * V_AABB(P_k), from the object's axis-aligned extents (metres)."""
    e = obj.extents
    return float(e.max() * e.prod())


def largest_first(objects: list[CatalogObject]) -> list[CatalogObject]:
    """Decreasing s_k; ties keep the given order."""
    return sorted(objects, key=sequencing_score, reverse=True)
