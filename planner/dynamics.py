"""The kinematic bicycle model, vectorised over the horizon.

State ``[x, y, yaw, v]``: position of the reference point [m] (the rear-axle
centre), heading [rad], signed speed [m/s] (negative = reversing).
Controls ``(a, u)`` in [-1, 1] are scaled outside the network:
``accel = a * max_accel`` [m/s^2]; ``u * MAX_STEER`` is the steering angle
[rad]. (The paper's unicycle, with ``u`` a heading rate, was an option that no
preset, ablation or stored model used; it was removed, docs/history.md.)

Integration is semi-implicit Euler, which makes every update a cumulative
sum, so the whole horizon is a handful of tensor ops (no Python loop over t):

    v[t+1]   = clip(v0 + dt * sum_{s<=t} accel[s], +-MAX_SPEED)
    yaw[t+1] = yaw[t] + dt * omega[t],  omega = v[t+1] tan(delta[t]) / L  (bicycle)
    p[t+1]   = p[t] + dt * v[t+1] * (cos yaw[t+1], sin yaw[t+1])
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from planner.config import DynamicsConfig, VehicleConfig

MAX_STEER_DEG = 40.0  # steering-angle limit [deg]: a car's full lock
MAX_STEER = math.radians(MAX_STEER_DEG)  # the same in [rad]: control u in [-1, 1] is scaled by it
MAX_SPEED = 20.0      # speed clamp, both directions [m/s]: above the 15 m/s the training scenes reach
#                       (planner.synthetic.MAX_SPEED), so it bounds a plan without shaping one that tracks vd


def rollout(state0: Tensor, controls: Tensor, dyn: DynamicsConfig, veh: VehicleConfig,
            dt: float | None = None) -> Tensor:
    """Roll the model forward.

    ``state0: (..., 4) [x m, y m, yaw rad, v m/s]``, ``controls: (..., T, 2)`` in [-1, 1]
    -> states after each step ``(..., T, 4)``. Differentiable in both inputs.
    """
    dt = dyn.dt if dt is None else dt
    accel = controls[..., 0] * dyn.max_accel
    steer = controls[..., 1] * MAX_STEER
    v = (state0[..., 3:4] + dt * torch.cumsum(accel, dim=-1)).clamp(-MAX_SPEED, MAX_SPEED)
    omega = v * torch.tan(steer) / veh.wheelbase
    yaw = state0[..., 2:3] + dt * torch.cumsum(omega, dim=-1)
    x = state0[..., 0:1] + dt * torch.cumsum(v * torch.cos(yaw), dim=-1)
    y = state0[..., 1:2] + dt * torch.cumsum(v * torch.sin(yaw), dim=-1)
    return torch.stack((x, y, yaw, v), dim=-1)


def step(state: Tensor, control: Tensor, dyn: DynamicsConfig, veh: VehicleConfig, dt: float) -> Tensor:
    """One step of length ``dt`` [s]: ``state (..., 4)``, ``control (..., 2)`` -> ``(..., 4)``.

    The same arithmetic as a one-step :func:`rollout` (bit for bit), without
    its cumulative sums: the feedback network calls it 30 times per plan.
    """
    v = (state[..., 3] + dt * (control[..., 0] * dyn.max_accel)).clamp(-MAX_SPEED, MAX_SPEED)
    steer = control[..., 1] * MAX_STEER
    omega = v * torch.tan(steer) / veh.wheelbase
    yaw = state[..., 2] + dt * omega
    return torch.stack((state[..., 0] + dt * (v * torch.cos(yaw)), state[..., 1] + dt * (v * torch.sin(yaw)), yaw, v),
                       dim=-1)


def step_floats(state: tuple[float, float, float, float], control: tuple[float, float], dyn: DynamicsConfig,
                veh: VehicleConfig, dt: float) -> tuple[float, float, float, float]:
    """:func:`step` for one vehicle on Python floats (float64): ``(x, y, yaw, v), (a, u) -> (x, y, yaw, v)``.

    The closed loop moves its ego with this every SUMO step; the same
    arithmetic in the same order as :func:`step` on float64 tensors (tested),
    without a dozen tensor dispatches per step.
    """
    x, y, yaw, v = state
    v = min(max(v + dt * (control[0] * dyn.max_accel), -MAX_SPEED), MAX_SPEED)
    steer = control[1] * MAX_STEER
    omega = v * math.tan(steer) / veh.wheelbase
    yaw = yaw + dt * omega
    return x + dt * (v * math.cos(yaw)), y + dt * (v * math.sin(yaw)), yaw, v


def initial_state(v0: Tensor, h0: Tensor) -> Tensor:
    """Ego-frame start state: at the origin with heading ``h0``. ``(B,) -> (B, 4)``."""
    z = torch.zeros_like(v0)
    return torch.stack((z, z, h0, v0), dim=-1)


def box_center(states: Tensor, veh: VehicleConfig) -> Tensor:
    """Centre of the ego box for reference-point states ``(..., 4)`` -> ``(..., 2) [m]``."""
    yaw = states[..., 2]
    off = veh.center_offset
    return states[..., :2] + off * torch.stack((torch.cos(yaw), torch.sin(yaw)), -1)
