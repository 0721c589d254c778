"""Tier 2: self-imitation pulls the network only towards plans the cost prefers; its pool is built once."""

import math

import pytest
import torch

from planner.config import ConfigError, replace_path
from planner.model import PlannerNet, plan_cost, trajectory
from planner.openloop import contact, inside
from planner.dynamics import initial_state, rollout
from planner.self_imitation import Pool, build_pool, imitation_loss, reverse_start
from planner.synthetic import generate
from planner.train import train
from tests.planner.test_train import tiny


def _net_and_scenes(n=8):
    cfg = tiny()
    torch.manual_seed(0)
    net = PlannerNet(cfg.planner)
    scenes, _ = generate(n, 3, cfg.planner, cfg.synthetic)
    return cfg, net, scenes


def test_the_pull_is_weighted_by_how_much_cheaper_the_target_is():
    _, net, scenes = _net_and_scenes()
    with torch.no_grad():
        u = net(scenes)
        now = plan_cost(scenes, u, net.cfg)["total"]
    target = torch.zeros_like(u)
    err = (u - target).pow(2).mean((1, 2))
    # a target dearer than the network's plan: no pull at all
    loss, share = imitation_loss(net, scenes, target, now * 1.5)
    assert float(loss.detach()) == 0.0 and float(share) == 0.0
    # e^2 times cheaper: weight 1 (clamped), so the loss is the plain mean squared error
    loss, share = imitation_loss(net, scenes, target, now / math.exp(2))
    assert torch.isclose(loss, err.mean(), rtol=1e-5) and float(share) == 1.0
    # 1.2 times cheaper: weight log 1.2
    loss, _ = imitation_loss(net, scenes, target, now / 1.2)
    assert torch.isclose(loss, (err * math.log(1.2)).mean(), rtol=1e-4)
    # path space: the mean distance between the rolled-out positions, zero for the network's own plan
    loss, _ = imitation_loss(net, scenes, u, now / math.exp(2), space="path")
    assert float(loss.detach()) < 1e-5
    xy = trajectory(scenes, u, net.cfg)[..., :2]
    held = trajectory(scenes, target, net.cfg)[..., :2]
    loss, _ = imitation_loss(net, scenes, target, now / math.exp(2), space="path")
    assert torch.isclose(loss, (xy - held).norm(dim=-1).mean(), rtol=1e-4)
    # the gradient step moves the plans towards the target
    opt = torch.optim.SGD(net.parameters(), lr=0.05)
    loss, _ = imitation_loss(net, scenes, target, now / math.exp(2))
    opt.zero_grad()
    loss.backward()
    opt.step()
    with torch.no_grad():
        assert float((net(scenes) - target).pow(2).mean()) < float(err.mean())


def test_the_logit_pull_reaches_saturated_controls():
    _, net, scenes = _net_and_scenes()
    with torch.no_grad():
        net.head.bias.fill_(6.0)                  # every control within ~1e-5 of +1, as the network plans a full lock
        u = net(scenes)
        now = plan_cost(scenes, u, net.cfg)["total"]
    assert float(u.min()) > 0.9999
    target = -torch.ones_like(u)                  # full reverse at full right lock
    grads = {}
    for space in ("controls", "logits"):
        net.zero_grad()
        loss, _ = imitation_loss(net, scenes, target, now / math.exp(2), space=space)
        loss.backward()
        grads[space] = float(net.head.bias.grad.abs().max())
        if space == "logits":  # atanh of both, the target clipped to +-0.99 and the network's plan to 1 - 1e-6
            clip = torch.atanh(u.clamp(max=1 - 1e-6)) - math.atanh(-0.99)
            assert torch.isclose(loss, clip.pow(2).mean(), rtol=1e-4)
    assert grads["controls"] < 1e-4 and grads["logits"] > 100 * grads["controls"]


def test_with_hypotheses_the_pull_reaches_only_the_hypothesis_nearest_the_target():
    cfg = replace_path(replace_path(tiny(), "planner.model.hypotheses", 3), "planner.model.hypothesis_spread", 1.0)
    torch.manual_seed(0)
    net = PlannerNet(cfg.planner)
    scenes, _ = generate(8, 3, cfg.planner, cfg.synthetic)
    with torch.no_grad():
        props = net.proposals(scenes)
        now = plan_cost(scenes, net.select(scenes, props)[0], net.cfg)["total"]
    for space in ("controls", "path"):  # a target that is hypothesis 3's plan costs no pull in any space
        loss, share = imitation_loss(net, scenes, props[:, 2], now / math.exp(2), space=space)
        assert float(share) == 1.0 and float(loss.detach()) < 1e-5
    far = props[:, 2].flip(-1)          # another plan, nearer another hypothesis on some scenes
    loss, _ = imitation_loss(net, scenes, far, now / math.exp(2))
    err = (props - far[:, None]).pow(2).mean((2, 3))
    assert torch.isclose(loss, err.amin(1).mean(), rtol=1e-5)
    loss.backward()
    nearest = torch.bincount(err.argmin(1), minlength=3) > 0
    assert torch.equal(net.hyp_h0.grad.abs().sum(1) > 0, nearest)


def test_the_pool_is_no_dearer_than_the_networks_plans_and_round_trips(tmp_path):
    cfg, net, _ = _net_and_scenes()
    pool = build_pool(net, 6, 11, cfg.synthetic, iterations=5, chunk=4)
    assert pool.controls.shape == (6, cfg.planner.dynamics.horizon, 2) and pool.controls.abs().max() <= 1
    with torch.no_grad():
        own = plan_cost(pool.scenes, net.plan(pool.scenes), cfg.planner)["total"]
    assert (pool.cost <= own * (1 + 1e-5)).all() and (pool.cost < own).any()
    assert torch.allclose(plan_cost(pool.scenes, pool.controls, cfg.planner)["total"], pool.cost, rtol=1e-5)
    # a margin: the plans are optimised with a wider collision radius, their cost is still the training cost's
    wide = build_pool(net, 6, 11, cfg.synthetic, iterations=5, chunk=4, margin=2.0)
    assert torch.allclose(plan_cost(wide.scenes, wide.controls, cfg.planner)["total"], wide.cost, rtol=1e-5)
    assert not torch.allclose(wide.controls, pool.controls)
    pool.save(tmp_path / "p.pt", {"a": 1})
    back = Pool.load(tmp_path / "p.pt", {"a": 1}, cfg.planner)
    assert torch.equal(back.controls, pool.controls) and torch.equal(back.scenes.objects, pool.scenes.objects)
    assert torch.equal(back.clean, pool.clean)
    assert Pool.load(tmp_path / "p.pt", {"a": 2}, cfg.planner) is None     # built for another run
    (tmp_path / "bad.pt").write_bytes(b"not a pool")
    assert Pool.load(tmp_path / "bad.pt", {"a": 1}, cfg.planner) is None
    # clean: the open-loop figures' own contact and boundary tests on the pool's plans
    states = trajectory(pool.scenes, pool.controls, cfg.planner)
    assert torch.equal(pool.clean, ~contact(pool.scenes, states, cfg.planner) & inside(pool.scenes, states, cfg.planner))
    pool.clean = torch.tensor([False, True, False, False, True, False])
    _, u_clean, _ = pool.batch(20, 3, clean_only=True)
    assert all(any(torch.equal(u, pool.controls[i]) for i in (1, 4)) for u in u_clean)
    pool.clean = torch.zeros(6, dtype=torch.bool)                         # nothing clean: nothing pulls
    s_none, u_none, c_none = pool.batch(4, 3, clean_only=True)
    assert torch.isinf(c_none).all()
    assert float(imitation_loss(net, s_none, u_none, c_none)[0].detach()) == 0.0
    s1, u1, c1 = pool.batch(5, 7)
    s2, u2, c2 = pool.batch(5, 7)
    assert torch.equal(u1, u2) and torch.equal(c1, c2) and s1.batch == 5  # seeded


def test_the_reversing_start_backs_up_towards_the_road_heading_then_drives_on():
    cfg, _, scenes = _net_and_scenes(4)
    scenes.state[:, 0] = 0.0                                              # standing still
    scenes.state[:, 1] = torch.tensor([1.4, -1.4, 0.5, -0.5])             # turned left, right [rad]
    u = reverse_start(scenes, 30, 5)
    assert u.shape == (4, 30, 2) and u.abs().max() <= 1
    dyn, veh = cfg.planner.dynamics, cfg.planner.vehicle
    st = rollout(initial_state(scenes.state[:, 0], scenes.state[:, 1]), u, dyn, veh)
    v, yaw = st[..., 3], st[..., 2]
    side = torch.sign(scenes.state[:, 1])
    assert (v[:, 4] < 0).all() and (v[:, -1] > 0).all()                    # backs up, then forward
    # backing up turns the heading back towards the road's (0 in the frame h0 is measured in) ...
    assert (yaw[:, 4] * side < scenes.state[:, 1] * side - 0.1).all()
    # ... and driving forward at the opposite lock turns it further the same way
    assert (yaw[:, -1] * side < yaw[:, 4] * side - 0.1).all()


def test_reversing_starts_never_make_the_pool_dearer():
    cfg, net, _ = _net_and_scenes()
    plain = build_pool(net, 6, 11, cfg.synthetic, iterations=5, chunk=4)
    more = build_pool(net, 6, 11, cfg.synthetic, iterations=5, chunk=4, reverse=True)
    assert torch.equal(plain.scenes.state, more.scenes.state)
    assert (more.cost <= plain.cost * (1 + 1e-6)).all()
    assert torch.allclose(plan_cost(more.scenes, more.controls, cfg.planner)["total"], more.cost, rtol=1e-5)


def test_the_pool_draws_its_own_share_of_edge_scenes(tmp_path):
    from planner.train import imitation_pool

    cfg = tiny(**{"train.imitation_scenes": 40, "train.imitation_iterations": 1, "train.imitation_p_edge": 1.0,
                  "train.imitation_p_close": 0.0})
    net = PlannerNet(cfg.planner)
    pool = imitation_pool(cfg, tmp_path, lambda: net, progress=False)
    # every edge scene starts slow (0-3 m/s) and turned at least 45 deg
    assert (pool.scenes.state[:, 0] <= 3.0 + 1e-6).all() and (pool.scenes.state[:, 1].abs() >= math.radians(45) - 1e-6).all()


def test_the_pool_draws_its_own_share_of_blocked_lane_scenes(tmp_path):
    """imitation_p_block 1 on multi-lane roads: every pool scene is a blocked-lane start (<= 4 m/s,
    |h0| <= 20 deg, vd >= 5) although the run itself draws none; the run's scenes stay its own."""
    from planner.train import imitation_pool, scene_batch

    cfg = tiny(**{"train.imitation_scenes": 40, "train.imitation_iterations": 1, "train.imitation_p_block": 1.0,
                  "train.imitation_p_close": 0.0, "train.imitation_p_edge": 0.0, "synthetic.lanes_min": 2,
                  "synthetic.p_stop_row": 0.0})  # a stop row sets vd = 0
    assert cfg.synthetic.p_block == 0.0
    net = PlannerNet(cfg.planner)
    pool = imitation_pool(cfg, tmp_path, lambda: net, progress=False)
    v0, h0, vd = pool.scenes.state.unbind(-1)
    assert (v0 <= 4.0 + 1e-6).all() and (h0.abs() <= math.radians(20) + 1e-6).all() and (vd >= 5.0 - 1e-6).all()
    assert (scene_batch(cfg, 0, 0).state[:, 0] > 4.0).any()


def test_imitation_training_resumes_exactly_with_its_pool_kept_or_rebuilt(tmp_path):
    cfg = tiny(epochs=2, **{"train.imitation_scenes": 12, "train.imitation_iterations": 3,
                            "train.imitation_batch": 8, "train.imitation_weight": 5.0, "train.imitation_space": "path",
                            "train.compile": False})
    full = train(cfg, tmp_path / "full", progress=False)
    plain = train(replace_path(cfg, "train.imitation_scenes", 0), tmp_path / "plain", progress=False)
    assert (tmp_path / "full" / "imitation.pt").is_file() and not (tmp_path / "plain" / "imitation.pt").exists()
    assert not torch.equal(next(iter(full.state_dict().values())), next(iter(plain.state_dict().values())))
    for name, drop_pool in (("cut", False), ("cut_rebuilt", True)):
        train(cfg, tmp_path / name, progress=False, stop_after_epochs=1)
        if drop_pool:  # killed before the pool was saved: resuming rebuilds it from the start weights
            (tmp_path / name / "imitation.pt").unlink()
        resumed = train(cfg, tmp_path / name, resume=True, progress=False)
        for a, b in zip(full.state_dict().values(), resumed.state_dict().values()):
            assert torch.equal(a, b)


@pytest.mark.parametrize("key,value", [("train.imitation_scenes", -1), ("train.imitation_weight", -0.5),
                                       ("train.imitation_space", "states"), ("train.imitation_margin", -1.0),
                                       ("train.imitation_batch", 0), ("train.imitation_iterations", 0),
                                       ("train.imitation_p_edge", 1.5), ("train.imitation_p_close", float("nan")),
                                       ("train.imitation_p_block", 2.0)])
def test_bad_imitation_options_are_refused(key, value):
    with pytest.raises(ConfigError, match=key.split(".")[1]):
        replace_path(tiny(), key, value).validate()
