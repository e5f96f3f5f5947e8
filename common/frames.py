"""Rigid transforms as plain 4x4 float64 arrays, named ``T_parent_child``.

Compose so inner frames cancel: ``T_base_obj = T_base_cam @ T_cam_obj``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

SE3Array = NDArray[np.float64]  # shape (4, 4)
Vec3 = NDArray[np.float64]  # shape (3,)


def make_T(R: NDArray[np.float64], p: NDArray[np.float64]) -> SE3Array:
    """Build a transform from a 3x3 rotation and a translation in metres."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def invert_T(T: SE3Array) -> SE3Array:
    """Invert a rigid transform without a general matrix inverse."""
    R = T[:3, :3]
    p = T[:3, 3]
    return make_T(R.T, -R.T @ p)


def rot_x(a_rad: float) -> NDArray[np.float64]:
    """Rotation about x by ``a_rad``."""
    c, s = np.cos(a_rad), np.sin(a_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a_rad: float) -> NDArray[np.float64]:
    """Rotation about y by ``a_rad``."""
    c, s = np.cos(a_rad), np.sin(a_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a_rad: float) -> NDArray[np.float64]:
    """Rotation about z by ``a_rad``."""
    c, s = np.cos(a_rad), np.sin(a_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_angle_rad(R_a: NDArray[np.float64], R_b: NDArray[np.float64]) -> float:
    """Geodesic angle between two rotations."""
    cos = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def readonly(a: NDArray[np.generic]) -> NDArray[np.generic]:
    """Return ``a`` marked read-only, for numpy fields of frozen value objects."""
    a.setflags(write=False)
    return a
