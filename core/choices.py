"""The planners and ablations an episode can run: one list for the planner, the CLI and the API
(a small module, so that parsing a command line does not import torch)."""

from __future__ import annotations

from typing import Literal

Planner = Literal["cma", "hm-low", "hm-high"]
Ablation = Literal["A0", "A1", "A2", "A3"]
ABLATIONS: tuple[Ablation, ...] = ("A0", "A1", "A2", "A3")
PLANNERS: tuple[Planner, ...] = ("cma", "hm-low", "hm-high")
