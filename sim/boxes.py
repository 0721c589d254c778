"""Oriented boxes in numpy and numba: corners and the separating-axis gap (fast screens for the loop and the metrics).

A box is ``[cx m, cy m, yaw rad, length m, width m]``. The exact distance
lives in :func:`planner.geometry.box_box_distance` (torch); here are the
cheap vectorised pieces the closed loop and the record metrics share.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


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


def axes_one(yaw: float) -> np.ndarray:
    """:func:`axes` of one box ``(1, 2, 2)`` from a Python float (the loop's ego, every step)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[[c, s], [-s, c]]])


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
    lead = np.broadcast_shapes(a_corners.shape[:-2], a_axes.shape[:-2], b_corners.shape[:-2], b_axes.shape[:-2])
    flat = [np.ascontiguousarray(np.broadcast_to(x, lead + x.shape[-2:]), dtype=np.float64).reshape(-1, *x.shape[-2:])
            for x in (a_corners, a_axes, b_corners, b_axes)]
    out = np.empty(len(flat[0]))
    sat_gap_into(*flat, out)
    return out.reshape(lead)


@njit(cache=True)
def sat_gap_into(a_corners: np.ndarray, a_axes: np.ndarray, b_corners: np.ndarray, b_axes: np.ndarray,
                 out: np.ndarray) -> None:
    """:func:`sat_gap` of ``P`` box pairs written into ``out (P,)``: ``a_*`` hold ``P`` boxes or one
    (``(P or 1, 4, 2)``, ``(P or 1, 2, 2)``), as do ``b_*`` (the loop's one ego against every frozen box)."""
    for p in range(len(out)):
        ia, ib = min(p, len(a_corners) - 1), min(p, len(b_corners) - 1)
        gap = -np.inf
        for axis in range(4):
            ax = a_axes[ia, axis] if axis < 2 else b_axes[ib, axis - 2]
            a_lo, a_hi, b_lo, b_hi = np.inf, -np.inf, np.inf, -np.inf
            for c in range(4):
                pa = ax[0] * a_corners[ia, c, 0] + ax[1] * a_corners[ia, c, 1]
                pb = ax[0] * b_corners[ib, c, 0] + ax[1] * b_corners[ib, c, 1]
                a_lo, a_hi, b_lo, b_hi = min(a_lo, pa), max(a_hi, pa), min(b_lo, pb), max(b_hi, pb)
            gap = max(gap, b_lo - a_hi, a_lo - b_hi)
        out[p] = gap
