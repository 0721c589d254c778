"""Tier 1: the numpy box helpers against the torch geometry they screen for."""

import math

import numpy as np
import torch

from planner import geometry
from sim.boxes import axes, corners, corners_one, sat_gap


def test_corners_match_the_torch_geometry_and_the_scalar_path():
    rng = np.random.default_rng(0)
    b = rng.uniform(-1, 1, (20, 5)) * [50, 50, math.pi, 2, 1] + [0, 0, 0, 4, 2]
    want = geometry.box_corners(torch.from_numpy(b[:, :2]), torch.from_numpy(b[:, 2]),
                                torch.from_numpy(b[:, 3]), torch.from_numpy(b[:, 4])).numpy()
    assert np.allclose(corners(b[:, 0], b[:, 1], b[:, 2], b[:, 3], b[:, 4]), want, atol=1e-9)
    for i in range(len(b)):
        assert np.allclose(corners_one(*b[i]), want[i:i + 1], atol=1e-9)


def test_sat_gap_closed_forms():
    unit = corners([0.0], [0.0], [0.0], 2.0, 2.0)
    ax = axes([0.0])
    beside = corners([5.0], [0.0], [0.0], 2.0, 2.0)
    assert sat_gap(unit, ax, beside, ax)[0] == 3.0                     # parallel: the exact gap
    diag = corners([3.0], [3.0], [math.pi / 4], 2.0, 2.0)
    g = sat_gap(unit, ax, diag, axes([math.pi / 4]))[0]
    assert 0 < g <= 2 * math.sqrt(2) - 1 + 1e-9                        # below the true distance, 2 sqrt 2 - 1
    inside = corners([0.5], [0.0], [0.3], 2.0, 2.0)
    assert sat_gap(unit, ax, inside, axes([0.3]))[0] <= 0              # overlap


def test_sat_gap_matches_projections_written_out_and_broadcasts():
    rng = np.random.default_rng(1)
    b = rng.uniform(-1, 1, (30, 5)) * [8, 8, math.pi, 1, 0.5] + [0, 0, 0, 4.5, 1.8]
    c, ax = corners(*b.T), axes(b[:, 2])
    ego_c, ego_ax = c[:1], ax[:1]
    allax = np.concatenate((np.repeat(ego_ax, 30, 0), ax), 1)  # (30, 4, 2)
    pa, pb = allax @ np.repeat(ego_c, 30, 0).transpose(0, 2, 1), allax @ c.transpose(0, 2, 1)  # (30, 4 axes, 4 corners)
    want = np.maximum(pb.min(-1) - pa.max(-1), pa.min(-1) - pb.max(-1)).max(-1)
    assert np.allclose(sat_gap(ego_c, ego_ax, c, ax), want, atol=1e-12)
    grid = sat_gap(c[:, None], ax[:, None], c[None], ax[None])  # every pair, (30, 30)
    assert grid.shape == (30, 30) and np.allclose(grid[0], want, atol=1e-12) and np.allclose(grid, grid.T, atol=1e-12)
