"""Tier 2: synthetic scenes are valid, cover the stated ranges, and reproduce by seed."""

import math

import torch

from planner.config import PlannerConfig, SyntheticConfig
from planner.synthetic import generate

CFG, SYN = PlannerConfig(), SyntheticConfig()


def test_reproducible_by_seed():
    a, ia = generate(64, 11, CFG, SYN)
    b, ib = generate(64, 11, CFG, SYN)
    c, _ = generate(64, 12, CFG, SYN)
    assert a.digest() == b.digest() and torch.equal(ia.target_lane, ib.target_lane)
    assert a.digest() != c.digest()


def test_ranges_and_frame():
    s, info = generate(2000, 3, CFG, SYN)
    v0, h0, vd = s.state.unbind(-1)
    assert v0.min() >= 0 and v0.max() <= SYN.max_speed and vd.min() >= 0 and vd.max() <= SYN.max_speed
    assert h0.abs().max() <= math.radians(SYN.max_heading_deg) + 1e-6 and h0.abs().max() > math.radians(60)
    assert set(info.lanes.unique().tolist()) == {1, 2, 3, 4}
    assert (info.target_lane != info.current_lane).any() and (info.target_lane < info.lanes).all()
    # ego frame: the centerline's tangent at its point nearest the ego is +x
    d = s.centerline[:, 2] - s.centerline[:, 0]
    assert (torch.atan2(d[:, 1], d[:, 0]).abs() < 0.05).all()
    # the ego stands between the boundaries
    assert (s.left[:, 1, 1] > 0).all() and (s.right[:, 1, 1] < 0).all()
    # stop rows force vd = 0; objects exist and some scenes have none
    assert (vd[info.stop_row] == 0).all() and info.stop_row.any()
    n_obj = s.object_mask.sum(1)
    assert (n_obj == 0).any() and (n_obj == s.k_objects).any()
    # invalid slots are (0, 0)
    assert (s.objects[~s.object_mask] == 0).all()
    assert torch.isfinite(s.centerline).all()
