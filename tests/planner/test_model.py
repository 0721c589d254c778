"""Tier 2: the planner network's input handling."""

import dataclasses
import math

import pytest
import torch

from planner.runtime.compiled import fast_plan
from planner.config import ConfigError, PlannerConfig, SyntheticConfig
from planner.dynamics import initial_state, step
from planner.model import (FEEDBACK_FEATURES, POS_SCALE, REVERSE_STEPS, FeedbackFeatures, PlannerNet, check_config,
                           object_lane_offsets, object_weight, plan_cost, trajectory)
from planner.scene import Scene
from planner.synthetic import generate


def test_objects_beyond_range_do_not_change_the_plan():
    torch.manual_seed(0)
    cfg = PlannerConfig()
    net = PlannerNet(cfg)
    scenes, _ = generate(4, 3, cfg, SyntheticConfig(p_objects=0.0, p_stop_row=0.0))
    assert not scenes.object_mask.any()
    far = scenes.objects.clone()
    far[:, 0] = torch.tensor([-150.0, 3.0])          # a parked car far behind
    far[:, 1] = torch.tensor([40.0, 95.0])           # a parallel road
    mask = scenes.object_mask.clone()
    mask[:, :2] = True
    with_far = dataclasses.replace(scenes, objects=far, object_mask=mask)
    assert torch.equal(net.plan(with_far), net.plan(scenes))
    near = far.clone()
    near[:, 0] = torch.tensor([20.0, 0.0])
    assert not torch.equal(net.plan(dataclasses.replace(scenes, objects=near, object_mask=mask)), net.plan(scenes))


def test_object_fade_weights_and_grows_a_vehicle_into_the_input():
    cfg = PlannerConfig()
    faded = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, object_fade=30.0))
    objects = torch.zeros(1, 20, 2)
    objects[0, :5, 0] = torch.tensor([10.0, 70.0, 85.0, 99.0, 120.0])
    mask = torch.zeros(1, 20, dtype=torch.bool)
    mask[0, :5] = True
    line = torch.stack((torch.linspace(-5.0, 90.0, 20), torch.zeros(20)), -1)[None]
    scene = Scene(torch.tensor([[5.0, 0.0, 8.0]]), line, line + 2.0, line - 2.0, objects, mask)
    want = torch.zeros(1, 20)
    want[0, :4] = torch.tensor([1.0, 1.0, 0.5, 1.0 / 30.0])
    assert torch.allclose(object_weight(scene, faded), want, atol=1e-5)
    want[0, :4] = 1.0
    assert torch.equal(object_weight(scene, cfg), want)  # fade 0: the hard cut
    # a single car approaching from the range: its encoding starts at the empty road's
    torch.manual_seed(0)
    net = PlannerNet(dataclasses.replace(faded, model=dataclasses.replace(faded.model, feedback=True)))
    empty = dataclasses.replace(scene, object_mask=torch.zeros_like(mask))
    one = torch.zeros(1, 20, dtype=torch.bool)
    one[0, 3] = True  # the car at 99 m
    gaps = []
    for x in (99.9, 99.0, 90.0, 75.0):
        moved = objects.clone()
        moved[0, 3, 0] = x
        gaps.append((net.plan(dataclasses.replace(scene, objects=moved, object_mask=one))
                     - net.plan(empty)).abs().max().item())
    assert gaps[0] < 1e-3 and gaps[0] <= gaps[1] <= gaps[2] and gaps[3] > 10 * gaps[0]
    with pytest.raises(ConfigError, match="OBJECT_RANGE"):
        check_config(dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, object_fade=100.0)))


def feedback_cfg():
    cfg = PlannerConfig()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, hidden=16, obj_embed=8,
                                                              feedback=True))


def test_feedback_features_closed_form():
    cfg = feedback_cfg()
    xs = torch.linspace(-5.0, 90.0, 20)
    line = torch.stack((xs, torch.zeros(20)), -1)[None]
    objects = torch.zeros(1, 20, 2)
    objects[0, 0] = torch.tensor([20.0, 0.5])
    objects[0, 1] = torch.tensor([60.0, 0.0])
    objects[0, 2] = torch.tensor([11.0, 0.5])         # nearer, but an empty slot
    mask = torch.zeros(1, 20, dtype=torch.bool)
    mask[0, :2] = True
    scene = Scene(torch.tensor([[5.0, 0.0, 8.0]]), line, line + torch.tensor([0.0, 2.0]),
                  line - torch.tensor([0.0, 2.0]), objects, mask)
    f = FeedbackFeatures(scene, cfg)(torch.tensor([[10.0, 0.5, 0.1, 5.0]]))[0]
    assert f.shape == (FEEDBACK_FEATURES,)
    body = torch.tensor([10.0 * math.cos(0.1), -10.0 * math.sin(0.1)]) / POS_SCALE
    want = torch.tensor([0.5, 0.025, math.sin(0.1), math.cos(0.1), 0.5, -0.3, math.tanh(0.5 / 4), 0.1,
                         math.tanh(-1.5 / 4), math.tanh(2.5 / 4), body[0], body[1], 1.0])
    assert torch.allclose(f, want, atol=1e-5)
    none = dataclasses.replace(scene, object_mask=torch.zeros_like(mask))
    assert torch.equal(FeedbackFeatures(none, cfg)(torch.tensor([[10.0, 0.5, 0.1, 5.0]]))[0, -3:], torch.zeros(3))


def test_object_lane_offsets_closed_form_and_the_network_uses_them():
    """Straight road, centerline y = 0, boundaries y = +-2 (left = +2): a point at y has offsets
    tanh(y / 4), tanh((y - 2) / 4), tanh((y + 2) / 4); with object_lane on, a vehicle moved from the
    lane to the next one changes the plan through these inputs alone once the position weights are zero."""
    xs = torch.linspace(-5.0, 90.0, 20)
    line = torch.stack((xs, torch.zeros(20)), -1)[None]
    objects = torch.zeros(1, 20, 2)
    objects[0, :3] = torch.tensor([[20.0, 0.5], [35.0, -3.0], [-4.0, 2.5]])
    mask = torch.zeros(1, 20, dtype=torch.bool)
    mask[0, :3] = True
    scene = Scene(torch.tensor([[5.0, 0.0, 8.0]]), line, line + torch.tensor([0.0, 2.0]),
                  line - torch.tensor([0.0, 2.0]), objects, mask)
    y = objects[0, :3, 1]
    want = torch.tanh(torch.stack((y, y - 2.0, y + 2.0), -1) / 4.0)
    assert torch.allclose(object_lane_offsets(scene)[0, :3], want, atol=1e-6)
    # the open-loop RNN: its objects enter through the object MLP alone (the feedback net also sees the nearest)
    cfg = dataclasses.replace(PlannerConfig(), model=dataclasses.replace(PlannerConfig().model, object_lane=True))
    torch.manual_seed(0)
    net = PlannerNet(cfg)
    assert net.obj_mlp[0].in_features == 6
    with torch.no_grad():
        net.obj_mlp[0].weight[:, :3] = 0.0  # blind to positions: only the lane offsets tell the points apart
    moved = objects.clone()
    moved[0, 0, 1] = 3.5
    other = dataclasses.replace(scene, objects=moved)
    assert not torch.allclose(net.plan(scene), net.plan(other))
    assert torch.allclose(fast_plan(net)(other), net.plan(other), atol=1e-5)


def test_feedback_network_is_differentiable_and_traces():
    torch.manual_seed(0)
    cfg = feedback_cfg()
    net = PlannerNet(cfg)
    scenes, _ = generate(6, 2, cfg, SyntheticConfig())
    u = net(scenes)
    assert u.shape == (6, cfg.dynamics.horizon, 2) and u.abs().max() <= 1.0
    plan_cost(scenes, u, cfg)["total"].sum().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in net.parameters())
    assert net.cell.weight_ih.grad.abs().sum() > 0
    assert torch.allclose(fast_plan(net)(scenes), net.plan(scenes), atol=1e-5)


def test_feedback_poses_are_the_costed_trajectory():
    """The poses a feedback step sees are those the cost rolls out from the same controls."""
    torch.manual_seed(0)
    cfg = feedback_cfg()
    net = PlannerNet(cfg)
    scenes, _ = generate(5, 4, cfg, SyntheticConfig())
    u = net.plan(scenes)
    state, seen = initial_state(scenes.state[:, 0], scenes.state[:, 1]), []
    for t in range(cfg.dynamics.horizon):
        state = step(state, u[:, t], cfg.dynamics, cfg.vehicle, cfg.dynamics.dt)
        seen.append(state)
    assert torch.allclose(torch.stack(seen, 1), trajectory(scenes, u, cfg), atol=1e-3)


def test_feedback_step_equals_the_torch_cell_on_the_concatenated_input():
    """The hoisted context projection and hand-written gates are nn.GRUCell exactly."""
    torch.manual_seed(1)
    cfg = feedback_cfg()
    net = PlannerNet(cfg)
    scenes, _ = generate(5, 8, cfg, SyntheticConfig())
    with torch.no_grad():
        ctx = net.encode(scenes)
        state, h = initial_state(scenes.state[:, 0], scenes.state[:, 1]), torch.tanh(net.h0(ctx))
        feats, want = FeedbackFeatures(scenes, cfg), []
        for t in range(cfg.dynamics.horizon):
            inp = torch.cat((ctx, net.time[0, t].expand(5, 1), feats(state)), -1)
            h = net.cell(inp, h)
            u = torch.tanh(net.head(h))
            state = step(state, u, cfg.dynamics, cfg.vehicle, cfg.dynamics.dt)
            want.append(u)
        assert torch.allclose(net(scenes), torch.stack(want, 1), atol=1e-5)


def test_compiled_training_step_matches_the_eager_one():
    """torch.compile of the feedback recurrence and the cost: the same plan, cost and gradients to float rounding.

    Rounding differs (fused products), and where a pose sits at a switch of
    nearest segment or object a step's features and cost terms jump, so the 30
    steps amplify it (measured here: 14 of 16 costs within 3e-7 relative, the
    others 3e-4 and 3e-3; gradients within 0.25 % of their largest).
    """
    torch.manual_seed(2)
    cfg = feedback_cfg()
    scenes, _ = generate(16, 9, cfg, SyntheticConfig(p_turn=0.25))
    weights = PlannerNet(cfg).state_dict()
    runs = []
    for compiled in (False, True):
        net = PlannerNet(cfg)
        net.load_state_dict(weights)
        if compiled:
            net.compile_training_step()
        u = net(scenes)
        total = plan_cost(scenes, u, cfg, compiled=compiled)["total"]
        torch.log1p(total / cfg.dynamics.horizon).mean().backward()
        runs.append((u.detach(), total.detach(), [p.grad for p in net.parameters()]))
    (u0, c0, g0), (u1, c1, g1) = runs
    rel = (c1 - c0).abs() / c0
    # a pose equidistant from two segments (outside a polyline's corner) takes either one's heading,
    # which rounding decides: such scenes differ by a step's heading error (measured: 2 of 16)
    assert torch.allclose(u1, u0, atol=1e-3) and (rel > 1e-5).sum() <= 3 and rel.max() < 1e-2
    for a, b in zip(g0, g1):
        assert (b - a).abs().max() <= 0.02 * a.abs().max()
    eager = PlannerNet(cfg)
    eager.load_state_dict(weights)
    assert torch.equal(net.plan(scenes), eager.plan(scenes))  # plans without a gradient keep the eager step


def spread(net, std=1.0):
    """``net`` with offsets of their own for hypotheses 2.. (seeded by the caller), as a network whose
    hypotheses training moved apart has (a new network's start at zero)."""
    with torch.no_grad():
        for name in ("hyp_h0", "hyp_input"):
            if hasattr(net, name):
                getattr(net, name)[1:].normal_(0.0, std)
    return net


@pytest.mark.parametrize("feedback", [True, False])
def test_hypotheses_plan_the_cheapest_and_only_each_scenes_winner_learns(feedback):
    torch.manual_seed(0)
    one_cfg = dataclasses.replace(feedback_cfg(), model=dataclasses.replace(feedback_cfg().model, feedback=feedback))
    cfg = dataclasses.replace(one_cfg, model=dataclasses.replace(one_cfg.model, hypotheses=3))
    one, net = PlannerNet(one_cfg), PlannerNet(cfg)
    extra = {k: v for k, v in net.state_dict().items() if k.startswith("hyp_")}
    assert sorted(extra) == (["hyp_h0", "hyp_input"] if feedback else ["hyp_h0"])
    assert all(not v.any() for v in extra.values())   # every hypothesis starts at zero offsets
    spread(net)                                       # as training may move them (but the first's)
    net.load_state_dict({**one.state_dict(), **{k: v for k, v in net.state_dict().items() if k.startswith("hyp_")}})
    scenes, _ = generate(16, 4, cfg, SyntheticConfig())
    props = net.proposals(scenes)
    assert props.shape == (16, 3, cfg.dynamics.horizon, 2)
    # the first hypothesis has zero offsets: the one-plan network's plan
    assert torch.allclose(props[:, 0], one(scenes), atol=1e-6)
    u, cost = net.select(scenes, props)
    each = torch.stack([plan_cost(scenes, props[:, j], cfg)["total"] for j in range(3)], 1)
    assert torch.allclose(cost, each, rtol=1e-5)
    best = each.argmin(1)
    assert torch.equal(u, props[torch.arange(16), best]) and torch.equal(net(scenes), u)
    assert len(set(best.tolist())) > 1              # offsets of their own win somewhere
    # a loss on the chosen plans reaches only the offsets of hypotheses that won a scene
    plan_cost(scenes, net(scenes), cfg)["total"].sum().backward()
    won = torch.bincount(best, minlength=3) > 0
    assert torch.equal(net.hyp_h0.grad.abs().sum(1) > 0, won)
    assert torch.allclose(fast_plan(net)(scenes), net.plan(scenes), atol=1e-5)
    with pytest.raises(ConfigError, match="hypotheses"):
        dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, hypotheses=0)).validate()


@pytest.mark.parametrize("feedback", [True, False])
def test_reverse_hypotheses_start_slow_plans_in_reverse_gear_and_must_beat_the_forward_ones_by_the_margin(feedback):
    torch.manual_seed(1)
    base = dataclasses.replace(feedback_cfg(), model=dataclasses.replace(feedback_cfg().model, feedback=feedback,
                                                                        hypotheses=3))
    cfg = dataclasses.replace(base, model=dataclasses.replace(base.model, reverse_hypotheses=1))
    plain, geared = spread(PlannerNet(base)), PlannerNet(cfg)
    geared.load_state_dict(plain.state_dict())      # the gear adds no weights
    scenes, _ = generate(8, 6, cfg, SyntheticConfig())
    v0 = torch.tensor([0.0, 0.0, 0.5, -2.0, 0.51, 3.0, 8.0, 15.0])   # REVERSE_SPEED 0.5: the first four engage
    scenes = dataclasses.replace(scenes, state=torch.cat((v0[:, None], scenes.state[:, 1:]), 1))
    slow = v0 <= 0.5
    assert torch.equal(geared.engaged(scenes), torch.stack((torch.zeros_like(slow), torch.zeros_like(slow), slow), 1))
    p0, p1 = plain.proposals(scenes), geared.proposals(scenes)
    assert torch.equal(p1[:, :2], p0[:, :2])         # forward hypotheses unchanged
    assert torch.equal(p1[~slow], p0[~slow])          # at speed no gear engages
    # slow starts: the same controls negated while in reverse gear; then forward (fed the pose reached, with feedback)
    first = 1 if feedback else REVERSE_STEPS
    assert torch.equal(p1[slow, 2, :first], -p0[slow, 2, :first])
    if feedback:
        assert not torch.allclose(p1[slow, 2, REVERSE_STEPS:], p0[slow, 2, REVERSE_STEPS:])
    else:
        assert torch.equal(p1[slow, 2, REVERSE_STEPS:], p0[slow, 2, REVERSE_STEPS:])
    # from standstill the throttle the forward gear would give pushes backwards: v1 = -a * max_accel * dt
    v1 = trajectory(scenes, p1[:, 2], cfg)[:2, 0, 3]
    assert torch.allclose(v1, -p0[:2, 2, 0, 0] * cfg.dynamics.max_accel * cfg.dynamics.dt, atol=1e-6)
    assert torch.allclose(fast_plan(geared)(scenes), geared.plan(scenes), atol=1e-5)
    # the choice: a reverse plan 10 % cheaper than the best forward one loses (margin 0.2), 30 % cheaper wins;
    # at speed the same hypothesis drives forward and needs no margin
    cost = torch.tensor([[100.0, 120.0, 90.0], [100.0, 120.0, 70.0]]).repeat(4, 1)
    _, got = geared.select(scenes, p1, cost)
    best = torch.tensor([0, 2, 0, 2, 2, 2, 2, 2])
    assert torch.equal(geared.select(scenes, p1, cost)[0], p1[torch.arange(8), best]) and torch.equal(got, cost)
    assert torch.equal(geared.choose(scenes, cost), best)
    for key, bad in (("reverse_hypotheses", 3), ("reverse_hypotheses", -1)):
        with pytest.raises(ConfigError, match=key):
            dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, **{key: bad})).validate()
    with pytest.raises(ConfigError, match="REVERSE_STEPS"):  # a horizon shorter than the gear's steps
        check_config(dataclasses.replace(cfg, dynamics=dataclasses.replace(cfg.dynamics, horizon=REVERSE_STEPS - 1)))


def test_forward_twin_plans_what_a_gear_that_repeats_a_forward_hypothesis_plans_at_speed():
    torch.manual_seed(2)
    m = feedback_cfg().model
    cfg = dataclasses.replace(feedback_cfg(), model=dataclasses.replace(m, hypotheses=2, reverse_hypotheses=1))
    net = PlannerNet(cfg).eval()
    twin = net.forward_twin()
    assert twin is not None and twin.cfg.model.hypotheses == 1 and twin.cfg.model.reverse_hypotheses == 0
    scenes, _ = generate(6, 8, cfg, SyntheticConfig())
    v0 = torch.tensor([0.6, 2.0, 5.0, 9.0, 12.0, 15.0])
    fast = dataclasses.replace(scenes, state=torch.cat((v0[:, None], scenes.state[:, 1:]), 1))
    still = dataclasses.replace(fast, state=fast.state * torch.tensor([0.0, 1.0, 1.0]))
    with torch.no_grad():
        assert torch.allclose(twin.plan(fast), net.plan(fast), atol=1e-6)
        p = net.proposals(still)
        assert not torch.allclose(p[:, 0], p[:, 1])      # from standstill the copy drives in reverse gear
        planner = fast_plan(net)
        assert planner.twin_runtime in ("torchscript", "eager")   # no library cached here: the twin's trace
        for i in range(6):                               # batch 1, the closed loop's: the twin's path at speed
            assert torch.allclose(planner(fast[i]), net.plan(fast[i]), atol=1e-5)
            assert torch.allclose(planner(still[i]), net.plan(still[i]), atol=1e-5)
    # a gear hypothesis with offsets of its own is no copy
    assert spread(PlannerNet(cfg)).forward_twin() is None
    assert PlannerNet(feedback_cfg()).forward_twin() is None
    # equal but trained (non-zero) offsets of the only forward hypothesis: a one-plan twin has none to carry them
    moved = PlannerNet(cfg)
    with torch.no_grad():
        moved.hyp_h0.add_(0.1)
    assert moved.forward_twin() is None


def _sized_scene(n: int, k: int) -> Scene:
    line = torch.stack((torch.linspace(-5.0, 90.0, n), torch.zeros(n)), -1)[None]
    objects = torch.zeros(1, k, 2)
    objects[0, 0] = torch.tensor([20.0, 0.5])
    mask = torch.zeros(1, k, dtype=torch.bool)
    mask[0, 0] = True
    return Scene(torch.tensor([[5.0, 0.0, 8.0]]), line, line + 2.0, line - 2.0, objects, mask)


def test_the_network_refuses_a_scene_of_other_sizes_than_its_config_before_any_runtime():
    """n != scene.n_points, k != scene.k_objects: a SceneError naming it from plan() and from both compiled
    paths (a cached library would read out of bounds: n=40 used the first 20 points, n=10 gave NaN)."""
    from planner.scene import SceneError

    torch.manual_seed(0)
    cfg = PlannerConfig()
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, hidden=16),
                              dynamics=dataclasses.replace(cfg.dynamics, horizon=8))
    net = PlannerNet(cfg).eval()
    fast = fast_plan(net)
    assert fast.runtime in ("torchscript", "eager")  # no library is cached for this network
    n, k = cfg.scene.n_points, cfg.scene.k_objects
    good = _sized_scene(n, k)
    want = net.plan(good)
    assert torch.isfinite(want).all() and torch.equal(fast(good), want) and torch.equal(fast.general(good), want)
    cases = {(2 * n, k): f"n={2 * n} points per polyline, the config has scene.n_points={n}",
             (n // 2, k): f"n={n // 2} points per polyline",
             (n, 3): f"k=3 object slots, the config has scene.k_objects={k}",
             (n + 1, k + 1): f"n={n + 1} points per polyline.*k={k + 1} object slots"}
    for (n2, k2), message in cases.items():
        bad = _sized_scene(n2, k2)
        for f in (net.plan, fast, fast.general):
            with pytest.raises(SceneError, match=message):
                f(bad)
        with pytest.raises(SceneError, match=message):  # batch 2: the other branch of the fast path
            fast(Scene.cat([bad, bad]))
    assert torch.equal(net.plan(good), want)  # nothing was left half-built by the refusals
