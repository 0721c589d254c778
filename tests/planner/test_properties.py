"""Property tests (hypothesis): random finite and non-finite values, shapes and sizes.

``Scene`` constructs from any well-shaped finite float tensors and raises
:class:`SceneError` (nothing else) for a non-finite value, a wrong shape or
dtype, or a non-tensor; the network's ``plan`` and its compiled path
(TorchScript here: no library is cached for a tiny network) refuse a Scene
that does not fit its config with a SceneError and plan a fitting one to
finite controls in [-1, 1].
"""

from __future__ import annotations

import dataclasses

import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.runtime.compiled import fast_plan
from planner.config import PlannerConfig
from planner.model import PlannerNet
from planner.scene import SCENE_FIELDS, Scene, SceneError

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FLOATS = ("state", "centerline", "left", "right", "objects")
BAD = (float("nan"), float("inf"), float("-inf"))


def finite(lo: float = -1e4, hi: float = 1e4):
    return st.floats(float(np.float32(lo)), float(np.float32(hi)), allow_nan=False, allow_infinity=False, width=32)


@st.composite
def scene_arrays(draw, b=st.integers(1, 3), n=st.integers(2, 8), k=st.integers(0, 4), values=finite()):
    """Valid Scene arrays (state, centerline, left, right, objects, object_mask) of random sizes and values."""
    b, n, k = draw(b), draw(n), draw(k)
    arr = [draw(hnp.arrays(np.float32, shape, elements=values)) for shape in ((b, 3), (b, n, 2), (b, n, 2),
                                                                            (b, n, 2), (b, k, 2))]
    arr.append(draw(hnp.arrays(np.bool_, (b, k))))
    return arr


def tensors(arrays) -> list[torch.Tensor]:
    return [torch.from_numpy(np.array(a)) for a in arrays]


@FAST
@given(scene_arrays())
def test_valid_arrays_construct(arrays):
    s = Scene(*tensors(arrays))
    b, n, k = arrays[1].shape[0], arrays[1].shape[1], arrays[4].shape[1]
    assert (s.batch, s.n_points, s.k_objects) == (b, n, k)
    assert torch.equal(s.centerline, torch.from_numpy(arrays[1]))
    assert s[0].batch == 1 and Scene.cat([s, s]).batch == 2 * b


@FAST
@given(scene_arrays(), st.sampled_from(FLOATS), st.sampled_from(BAD), st.data())
def test_a_non_finite_value_is_a_scene_error(arrays, field, bad, data):
    i = SCENE_FIELDS.index(field)
    a = arrays[i]
    if a.size == 0:  # no objects slot to spoil: spoil the state instead
        i, field, a = 0, "state", arrays[0]
    flat = a.reshape(-1)
    flat[data.draw(st.integers(0, flat.size - 1))] = bad
    with pytest.raises(SceneError, match=f"{field} has non-finite values"):
        Scene(*tensors(arrays))


def _reshaped(a: np.ndarray, how: str) -> np.ndarray:
    if how == "drop_dim":
        return a.reshape(-1) if a.ndim > 1 else a.reshape(1, 1, -1)
    if how == "extra_dim":
        return a[None]
    if how == "last_dim":
        return np.concatenate([a, a[..., :1]], -1) if a.shape[-1] else np.zeros(a.shape[:-1] + (1,), a.dtype)
    if how == "batch":
        return np.concatenate([a, a[:1]], 0)
    raise AssertionError(how)


@FAST
@given(scene_arrays(), st.sampled_from(SCENE_FIELDS), st.sampled_from(("drop_dim", "extra_dim", "last_dim", "batch")))
def test_a_wrong_shape_is_a_scene_error(arrays, field, how):
    i = SCENE_FIELDS.index(field)
    arrays[i] = _reshaped(arrays[i], how)
    with pytest.raises(SceneError):
        Scene(*tensors(arrays))


@FAST
@given(scene_arrays(n=st.integers(2, 6)), st.sampled_from(("left", "right")), st.integers(-1, 3))
def test_polylines_of_different_lengths_or_one_point_are_a_scene_error(arrays, field, dn):
    i = SCENE_FIELDS.index(field)
    n = arrays[1].shape[1]
    if dn == 0:  # every polyline down to one point
        for j in (1, 2, 3):
            arrays[j] = arrays[j][:, :1]
    else:
        m = max(n + dn, 1) if n + dn != n else n + 1
        arrays[i] = np.resize(arrays[i], (arrays[i].shape[0], m, 2)).astype(np.float32)
    with pytest.raises(SceneError):
        Scene(*tensors(arrays))


@FAST
@given(scene_arrays(), st.sampled_from(SCENE_FIELDS),
       st.sampled_from(("int", "float64_mask", "list", "numpy", "none")))
def test_a_wrong_type_or_dtype_is_a_scene_error(arrays, field, kind):
    i = SCENE_FIELDS.index(field)
    ts = tensors(arrays)
    if kind == "int":
        ts[i] = ts[i].to(torch.int64)
    elif kind == "float64_mask":
        if field != "object_mask":
            ts[i] = ts[i].to(torch.float64)  # float64 is floating point: valid for the float fields
            Scene(*ts)
            return
        ts[i] = ts[i].to(torch.float64)
    elif kind == "list":
        ts[i] = ts[i].tolist()
    elif kind == "numpy":
        ts[i] = arrays[i]
    else:
        ts[i] = None
    with pytest.raises(SceneError):
        Scene(*ts)


@FAST
@given(st.lists(finite(-1e3, 1e3), min_size=0, max_size=6).map(tuple) | st.just(None) | st.text(max_size=3),
       st.lists(st.tuples(finite(-100, 100), finite(-100, 100)), min_size=0, max_size=5))
def test_from_polylines_refuses_a_bad_state_or_polyline_with_a_scene_error(state, line):
    """``Scene.from_polylines``: any state that is not 3 finite numbers, any polyline with fewer than two
    distinct points, a SceneError; otherwise a Scene of the sizes asked for."""
    ok_state = isinstance(state, tuple) and len(state) == 3
    ok_line = len({tuple(np.float32(p)) for p in line}) >= 2
    pts = np.array(line, dtype=np.float32).reshape(-1, 2)
    if ok_state and ok_line:
        try:
            s = Scene.from_polylines(state, pts, pts + 2.0, pts - 2.0, n=7, k=3)
        except SceneError:  # a line whose shifted copies are not distinct in float32 (huge coordinates)
            return
        assert (s.batch, s.n_points, s.k_objects) == (1, 7, 3)
        return
    with pytest.raises(SceneError):
        Scene.from_polylines(state, pts, pts + 2.0, pts - 2.0, n=7, k=3)


# ---- the network -------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny():
    torch.manual_seed(0)
    cfg = PlannerConfig()
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, hidden=16),
                              dynamics=dataclasses.replace(cfg.dynamics, horizon=6))
    net = PlannerNet(cfg).eval()
    return net, fast_plan(net)


def _fitting(draw, cfg, b: int, n: int | None = None, k: int | None = None) -> Scene:
    n = cfg.scene.n_points if n is None else n
    k = cfg.scene.k_objects if k is None else k
    state = np.stack([draw(hnp.arrays(np.float32, (b,), elements=finite(0, 40))),
                      draw(hnp.arrays(np.float32, (b,), elements=finite(-3.2, 3.2))),
                      draw(hnp.arrays(np.float32, (b,), elements=finite(0, 40)))], -1)
    pts = [draw(hnp.arrays(np.float32, (b, n, 2), elements=finite(-500, 500))) for _ in range(3)]
    obj = draw(hnp.arrays(np.float32, (b, k, 2), elements=finite(-500, 500)))
    mask = draw(hnp.arrays(np.bool_, (b, k)))
    return Scene(*tensors([state, *pts, obj, mask]))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data(), st.integers(1, 3))
def test_a_fitting_scene_plans_finite_controls_in_range(tiny, data, b):
    net, fast = tiny
    scene = _fitting(data.draw, net.cfg, b)
    u = net.plan(scene)
    assert u.shape == (b, net.cfg.dynamics.horizon, 2)
    assert torch.isfinite(u).all() and (u.abs() <= 1.0).all()
    assert torch.allclose(fast(scene), u, atol=1e-5)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.data(), st.integers(1, 2), st.integers(2, 45), st.integers(0, 25))
def test_a_scene_that_does_not_fit_the_config_is_a_scene_error(tiny, data, b, n, k):
    net, fast = tiny
    cfg = net.cfg.scene
    if (n, k) == (cfg.n_points, cfg.k_objects):
        n += 1
    scene = _fitting(data.draw, net.cfg, b, n, k)
    for f in (net.plan, fast, fast.general):
        with pytest.raises(SceneError, match="does not fit the network"):
            f(scene)


@pytest.mark.parametrize("thing", [None, "scene", (1, 2, 3), torch.zeros(1, 3)])
def test_the_network_plans_only_a_scene(tiny, thing):
    net, fast = tiny
    for f in (net.plan, fast):
        with pytest.raises(SceneError, match="plans a Scene"):
            f(thing)
