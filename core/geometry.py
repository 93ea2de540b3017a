"""Rigid-transform helpers, batched first, in numpy and torch."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from scipy.spatial.transform import Rotation


def axis_angle_to_matrix(theta: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula, batched.

    theta: (B, 3) rotation vectors, radians -> (B, 3, 3) rotation matrices.
    Stable at theta = 0 (second-order Taylor terms below 1e-6 rad).
    """
    if theta.ndim != 2 or theta.shape[-1] != 3:
        raise ValueError(f"theta must have shape (B, 3), got {tuple(theta.shape)}")
    angle_sq = (theta * theta).sum(-1, keepdim=True)  # (B, 1)
    angle = angle_sq.clamp_min(1e-12).sqrt()
    small = angle_sq < 1e-12
    a = torch.where(small, 1.0 - angle_sq / 6.0, torch.sin(angle) / angle)
    b = torch.where(small, 0.5 - angle_sq / 24.0, (1.0 - torch.cos(angle)) / angle_sq.clamp_min(1e-12))
    x, y, z = theta.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).view(-1, 3, 3)
    eye = torch.eye(3, dtype=theta.dtype, device=theta.device).expand_as(K)
    return eye + a[..., None] * K + b[..., None] * (K @ K)


def pose_matrix(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """R: (3, 3), t: (3,) -> (4, 4) homogeneous transform."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def xyz_rpy_to_matrix(xyz: np.ndarray | Sequence[float], rpy: np.ndarray | Sequence[float]) -> np.ndarray:
    """Position (m) and extrinsic roll-pitch-yaw about x, y, z (rad) -> (4, 4)."""
    R = Rotation.from_euler("xyz", rpy).as_matrix()
    return pose_matrix(R, np.asarray(xyz, dtype=float))


def matrix_to_xyz_rpy(T: np.ndarray) -> tuple[list[float], list[float]]:
    return T[:3, 3].tolist(), Rotation.from_matrix(T[:3, :3]).as_euler("xyz").tolist()


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """T: (4, 4), points: (N, 3) -> (N, 3)."""
    return points @ T[:3, :3].T + T[:3, 3]


def tilt_between(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Angle (rad) between two poses' or rotations' views of the world's up (row 2 of each
    rotation: up in the object's frame): how far one is turned over from the other, any turn
    about the world's z aside. The objects' own z axes turn with a yaw unless they stand
    upright: a box lying on its side (its mesh z horizontal) read a 30 deg yaw as 30 deg over."""
    return float(np.arccos(np.clip(T_a[2, :3] @ T_b[2, :3], -1.0, 1.0)))


def tilt_from_down(approach: np.ndarray) -> float:
    """Angle (rad) between an approach axis (3,) and world -z."""
    a = approach / np.linalg.norm(approach)
    return float(np.arccos(np.clip(-a[2], -1.0, 1.0)))
