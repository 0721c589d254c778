"""Oriented boxes in numpy: corners and the separating-axis gap (fast screens for the loop and the metrics).

A box is ``[cx m, cy m, yaw rad, length m, width m]``. The exact distance
lives in :func:`planner.geometry.box_box_distance` (torch); here are the
cheap vectorised pieces the closed loop and the record metrics share.
"""

from __future__ import annotations

import math

import numpy as np


def corners(cx, cy, yaw, length, width) -> np.ndarray:
    """Box corners ``(N, 4, 2)`` [m], same order as :func:`planner.geometry.box_corners`.

    ``cx, cy, yaw``: ``(N,)``; ``length, width``: scalars or ``(N,)``.
    """
    cx, cy, yaw = (np.asarray(a, dtype=float).reshape(-1) for a in (cx, cy, yaw))
    c, s = np.cos(yaw), np.sin(yaw)
    hl = np.broadcast_to(np.asarray(length, float) / 2, c.shape)
    hw = np.broadcast_to(np.asarray(width, float) / 2, c.shape)
    lx = np.stack((hl, -hl, -hl, hl), -1)
    ly = np.stack((hw, hw, -hw, -hw), -1)
    return np.stack((cx[:, None] + c[:, None] * lx - s[:, None] * ly,
                     cy[:, None] + s[:, None] * lx + c[:, None] * ly), -1)


def corners_one(cx: float, cy: float, yaw: float, length: float, width: float) -> np.ndarray:
    """:func:`corners` of one box ``(1, 4, 2)`` [m] from Python floats (the loop's ego, every step)."""
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = length / 2, width / 2
    return np.array([[[cx + c * lx - s * ly, cy + s * lx + c * ly]
                      for lx, ly in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))]])


def axes(yaw) -> np.ndarray:
    """The two unit axes (length, width direction) of each box: ``(N, 2 axes, 2)``."""
    yaw = np.asarray(yaw, dtype=float).reshape(-1)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack((c, s, -s, c), -1).reshape(-1, 2, 2)


def sat_gap(a_corners: np.ndarray, a_axes: np.ndarray, b_corners: np.ndarray, b_axes: np.ndarray) -> np.ndarray:
    """Largest gap [m] between the projections of boxes a and b on the four box axes (broadcast over leading dims).

    ``*_corners: (..., 4, 2)``, ``*_axes: (..., 2, 2)``. ``<= 0`` exactly when
    the boxes overlap (separating-axis theorem, exact for rectangles);
    ``> 0`` it is a lower bound on their distance, exact for parallel boxes
    beside or behind each other.
    """
    ax = np.concatenate(np.broadcast_arrays(a_axes, b_axes), -2)  # (..., 4, 2)
    pa = np.einsum("...ad,...cd->...ac", ax, np.broadcast_to(a_corners, ax.shape[:-2] + (4, 2)))
    pb = np.einsum("...ad,...cd->...ac", ax, np.broadcast_to(b_corners, ax.shape[:-2] + (4, 2)))
    gap = np.maximum(pb.min(-1) - pa.max(-1), pa.min(-1) - pb.max(-1))  # (..., 4)
    return gap.max(-1)
