"""Packing order: the largest-first rule s_k = max(dim) * V_AABB (paper Eq. sequencing)."""

from __future__ import annotations

import random

from core.catalog import Catalog, CatalogObject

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


def user_order(catalog: Catalog, sequence: str) -> tuple[str, ...]:
    """A sequence on a user's catalog (any set but the shipped one): Optimized (and YCB) is the
    paper's largest-first rule over all its objects, Random 1 and Random 2 are fixed shuffles
    of it (seeds 1, 2)."""
    ordered = [o.id for o in largest_first(list(catalog.objects.values()))]
    shuffle_seed = {"random1": 1, "random2": 2}.get(sequence)
    if shuffle_seed is None:
        return tuple(ordered)
    shuffled = list(ordered)
    random.Random(shuffle_seed).shuffle(shuffled)
    return tuple(shuffled)


def sequence_order(catalog: Catalog, sequence: str) -> tuple[str, ...]:
    """The ids the named sequence packs from `catalog`: the paper's fixed order on the shipped set
    it names; any other set (even one holding those ids and more) is packed whole, in its own
    order (`user_order`)."""
    shipped = SEQUENCES[sequence]
    return shipped if set(shipped) == set(catalog.objects) else user_order(catalog, sequence)
