"""Tier 1: the kinematic bicycle against closed forms; gradients through the horizon."""

import dataclasses
import math

import pytest
import torch

from planner.config import DynamicsConfig, VehicleConfig
from planner.dynamics import MAX_SPEED, MAX_STEER, rollout, step, step_floats

VEH = VehicleConfig()


def test_straight_constant_speed():
    dyn = DynamicsConfig()
    s0 = torch.tensor([[1.0, 2.0, 0.3, 5.0]])
    st = rollout(s0, torch.zeros(1, 30, 2), dyn, VEH)
    t = torch.arange(1, 31) * dyn.dt
    assert torch.allclose(st[0, :, 0], 1.0 + 5.0 * t * math.cos(0.3), atol=1e-4)
    assert torch.allclose(st[0, :, 1], 2.0 + 5.0 * t * math.sin(0.3), atol=1e-4)
    assert torch.allclose(st[0, :, 3], torch.full((30,), 5.0))


def test_constant_acceleration_speed_and_distance():
    dyn = DynamicsConfig()
    st = rollout(torch.tensor([[0.0, 0.0, 0.0, 2.0]]), torch.tensor([[[0.5, 0.0]]]).expand(1, 10, 2), dyn, VEH)
    a = 0.5 * dyn.max_accel
    n = torch.arange(1, 11)
    assert torch.allclose(st[0, :, 3], 2.0 + a * dyn.dt * n, atol=1e-5)
    # semi-implicit Euler: x_n = dt * sum_{i<=n} v_i
    assert torch.allclose(st[0, :, 0], dyn.dt * (2.0 * n + a * dyn.dt * n * (n + 1) / 2), atol=1e-4)


def test_constant_turn_lies_on_circle():
    dyn = DynamicsConfig()
    u, v = 0.25, 6.0
    st = rollout(torch.tensor([[0.0, 0.0, 0.0, v]]), torch.tensor([[[0.0, u]]]).expand(1, 30, 2), dyn, VEH)
    steer = u * MAX_STEER
    omega = v * math.tan(steer) / VEH.wheelbase
    dpsi = omega * dyn.dt
    assert torch.allclose(st[0, :, 2], dpsi * torch.arange(1, 31), atol=1e-5)
    # semi-implicit Euler moves along chords of length v dt at headings k dpsi: the vertices of a
    # regular polygon, on a circle of radius v dt / (2 sin(dpsi / 2))
    rad = v * dyn.dt / (2 * math.sin(dpsi / 2))
    pts = torch.cat((torch.zeros(1, 2), st[0, :, :2]))
    chords = torch.linalg.vector_norm(pts[1:] - pts[:-1], dim=-1)
    assert torch.allclose(chords, torch.full_like(chords, v * dyn.dt), atol=1e-4)
    # centre of the circle through three vertices equals the one through any other three
    def centre(a, b, c):
        ax, ay, bx, by, cx, cy = *a.tolist(), *b.tolist(), *c.tolist()
        d = 2 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
        ux = ((ax**2 + ay**2) * (by - cy) + (bx**2 + by**2) * (cy - ay) + (cx**2 + cy**2) * (ay - by)) / d
        uy = ((ax**2 + ay**2) * (cx - bx) + (bx**2 + by**2) * (ax - cx) + (cx**2 + cy**2) * (bx - ax)) / d
        return torch.tensor([ux, uy])
    c = centre(pts[0], pts[5], pts[10])
    assert torch.allclose(torch.linalg.vector_norm(pts - c, dim=-1), torch.full((31,), rad), rtol=1e-3)


def test_the_bicycle_cannot_turn_at_standstill():
    s0 = torch.tensor([[0.0, 0.0, 0.0, 0.0]])
    steer = torch.tensor([[[0.0, 1.0]]])
    assert step(s0, steer[:, 0], DynamicsConfig(), VEH, 0.1)[0, 2] == 0
    assert step(s0 + torch.tensor([0.0, 0.0, 0.0, 1.0]), steer[:, 0], DynamicsConfig(), VEH, 0.1)[0, 2] > 0


def test_reversing():
    dyn = DynamicsConfig()
    st = rollout(torch.tensor([[0.0, 0.0, 0.0, 0.0]]), torch.tensor([[[-1.0, 0.0]]]).expand(1, 10, 2), dyn, VEH)
    assert (st[0, :, 3] < 0).all() and (st[0, 1:, 0] < 0).all()
    clamped = rollout(torch.tensor([[0.0, 0.0, 0.0, -19.0]]), torch.tensor([[[-1.0, 0.0]]]).expand(1, 10, 2),
                      dyn, VEH)
    assert clamped[0, :, 3].min() >= -MAX_SPEED


def test_step_equals_first_rollout_state():
    dyn = DynamicsConfig()
    s0 = torch.tensor([[0.5, -1.0, 0.2, 4.0]])
    u = torch.tensor([[[0.3, -0.2], [0.9, 0.9]]])
    assert torch.allclose(step(s0, u[:, 0], dyn, VEH, dyn.dt), rollout(s0, u, dyn, VEH)[:, 0])


def test_gradcheck_through_horizon():
    dyn = dataclasses.replace(DynamicsConfig(), horizon=8)
    s0 = torch.tensor([[0.1, 0.2, 0.3, 4.0]], dtype=torch.float64, requires_grad=True)
    u = (torch.rand(1, 8, 2, dtype=torch.float64) * 1.6 - 0.8).requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: rollout(a, b, dyn, VEH), (s0, u))


def test_step_on_floats_is_the_tensor_step_in_float64():
    """The closed loop's float step moves the ego exactly as ``step`` on float64 tensors."""
    dyn = DynamicsConfig()
    veh = VehicleConfig()
    g = torch.Generator().manual_seed(3)
    states = torch.rand(50, 4, generator=g, dtype=torch.float64) * torch.tensor([200.0, 200.0, 6.0, 40.0]) - \
        torch.tensor([100.0, 100.0, 3.0, 20.0], dtype=torch.float64)
    controls = torch.rand(50, 2, generator=g, dtype=torch.float64) * 2 - 1
    want = step(states, controls, dyn, veh, 0.1)
    for s, u, w in zip(states.tolist(), controls.tolist(), want):
        assert step_floats(tuple(s), tuple(u), dyn, veh, 0.1) == pytest.approx(w.tolist(), rel=1e-12, abs=1e-12)
