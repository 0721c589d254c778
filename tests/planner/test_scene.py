"""Tier 1: the Scene contract: validation, resampling constructor, persistence."""

import math

import pytest
import torch

from planner.scene import Scene, SceneError


def simple(**kw):
    args = dict(state=[5.0, 0.0, 5.0], centerline=[[-10, 0], [100, 0]], left=[[-10, 2], [100, 2]],
                right=[[-10, -2], [100, -2]], objects=[[10, 0]])
    args.update(kw)
    return Scene.from_polylines(args.pop("state"), args.pop("centerline"), args.pop("left"), args.pop("right"),
                                args.pop("objects"), n=20, spacing=5, k=4)


def test_resampling_constructor_any_input():
    # duplicates, very short, very long
    dup = [[-10, 0], [-10, 0], [0, 0], [0, 0], [3, 0]]
    long = [[x, 0] for x in range(-50, 2000)]
    for c in (dup, [[0, 0], [0.5, 0]], long):
        s = simple(centerline=c)
        assert s.centerline.shape == (1, 20, 2)
        assert torch.allclose(s.centerline[0, :, 0], torch.arange(-5.0, 95.0, 5.0), atol=1e-4)
        assert s.centerline[0, :, 1].abs().max() < 1e-5


def test_object_slots_nearest_k_and_mask():
    objs = [[50, 0], [10, 0], [30, 1], [20, -1], [5, 5], [70, 0]]
    s = simple(objects=objs)
    assert s.object_mask.tolist() == [[True] * 4]
    d = torch.linalg.vector_norm(s.objects[0], dim=-1)
    assert torch.allclose(d.sort().values, torch.tensor([math.hypot(5, 5), 10, math.hypot(20, 1), math.hypot(30, 1)]))
    few = simple(objects=[[8, 0]])
    assert few.object_mask.tolist() == [[True, False, False, False]] and (few.objects[0, 1:] == 0).all()


@pytest.mark.parametrize("bad", [
    dict(state=torch.zeros(2, 4)),
    dict(centerline=torch.zeros(2, 5, 3)),
    dict(objects=torch.zeros(3, 4, 2)),
    dict(object_mask=torch.zeros(2, 4)),
])
def test_validation_rejects_wrong_shapes(bad):
    base = dict(state=torch.zeros(2, 3), centerline=torch.zeros(2, 5, 2), left=torch.zeros(2, 5, 2),
                right=torch.zeros(2, 5, 2), objects=torch.zeros(2, 4, 2), object_mask=torch.zeros(2, 4, dtype=torch.bool))
    base.update(bad)
    with pytest.raises(SceneError):
        Scene(**base)


@pytest.mark.parametrize("state, message", [
    ([5.0, 0.0, 5.0, 1.0], r"state must be 3 numbers \[v0 m/s, h0 rad, vd m/s\], got 4"),
    ([5.0, 0.0], "got 2"),
    ([], "got 0"),
    ("fast", "got 'fast'"),
    ([5.0, 0.0, float("nan")], "state has non-finite"),
])
def test_from_polylines_names_a_bad_state(state, message):
    with pytest.raises(SceneError, match=message):  # was: a raw RuntimeError from reshape(1, 3)
        simple(state=state)


def test_validation_rejects_non_finite():
    s = simple()
    t = s.tensors()
    t["left"] = t["left"].clone()
    t["left"][0, 3, 1] = float("nan")
    with pytest.raises(SceneError, match="left has non-finite"):
        Scene(**t)
    with pytest.raises(SceneError, match="non-finite"):
        simple(centerline=[[0, 0], [float("inf"), 0]])
    with pytest.raises(SceneError, match="two distinct"):
        simple(centerline=[[1, 1], [1, 1]])


def test_save_load_round_trip_and_corruption(tmp_path):
    s = Scene.cat([simple(), simple(state=[3.0, 0.4, 8.0])])
    p = tmp_path / "s.pt"
    s.save(p, meta={"source": "test"})
    back, meta = Scene.load(p)
    assert back.digest() == s.digest() and meta == {"source": "test"}
    assert back[1].state.tolist() == [[3.0, pytest.approx(0.4), 8.0]]
    p.write_bytes(p.read_bytes()[:100])
    with pytest.raises(SceneError, match="not a readable scene file"):
        Scene.load(p)
    with pytest.raises(SceneError, match="no such scene file"):
        Scene.load(tmp_path / "missing.pt")
