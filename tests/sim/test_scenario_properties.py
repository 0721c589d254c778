"""Property tests (hypothesis) of scenario validation (:func:`sim.scenario.from_dict`): random edges, lanes,
positions, speeds, times and objects, valid and not, of any JSON type. A valid scenario builds; anything
invalid raises :class:`SimError` with a one-line message, never another exception type."""

from __future__ import annotations

import math

from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from sim.errors import SimError
from sim.network import load_network
from sim.scenario import NETWORK_DIR, Scenario, from_dict

NET = NETWORK_DIR / "straight.net.xml"  # edges S0 -> S1, 3 lanes, 200 m each
EDGES = ("S0", "S1")
FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

weird = (st.none() | st.booleans() | st.text(max_size=4) | st.lists(st.integers(), max_size=2)
         | st.dictionaries(st.text(max_size=2), st.integers(), max_size=1))
any_float = st.floats(allow_nan=True, allow_infinity=True) | st.floats(-1e3, 1e3)
numbers = any_float | st.integers(-10**20, 10**20) | st.integers(-5, 5)
lanes = (st.integers(-3, 5) | st.integers(-10**20, 10**20) | any_float | weird
         | st.sampled_from([math.inf, -math.inf, math.nan, 1.5, 1.0, True, "1"]))
edges = st.sampled_from(EDGES + ("", "S2", ":J_0", "s0")) | st.text(max_size=3) | weird


def maybe(values, good, bad=True):
    """Mostly valid ``good`` values, sometimes (``bad``) anything of ``values``."""
    return st.one_of(good, good, values) if bad else good


def scenarios(bad: bool = True):
    """Scenario mappings on the straight road: all valid with ``bad=False``, else often with bad fields."""
    def m(values, good):
        return maybe(values, good, bad)

    ego = st.fixed_dictionaries(
        {"lane": m(lanes, st.integers(0, 2)), "pos": m(numbers | weird, st.floats(0.0, 195.0)),
         "v0": m(numbers | weird, st.floats(0.0, 30.0))},
        # on any lane the box stays on the road (sim.scenario.check_start): a corner at most
        # 0.3 + 0.9 cos 10 deg + 3.6 sin 10 deg = 1.81 m from a 3.5 m lane's centre
        optional={"lateral": m(numbers | weird, st.floats(-0.3, 0.3)),
                  "h0_deg": m(numbers | weird, st.floats(-10.0, 10.0))})
    objects = st.lists(st.fixed_dictionaries(
        {"edge": m(edges, st.sampled_from(EDGES)), "lane": m(lanes, st.integers(0, 2)),
         "pos": m(numbers | weird, st.floats(0.0, 195.0))},
        optional={"length": m(numbers | weird, st.floats(1.0, 10.0)),
                  "width": m(numbers | weird, st.floats(1.0, 3.0))}), max_size=3)
    return st.fixed_dictionaries(
        {"network": st.just(str(NET)),
         "route": m(st.lists(edges, max_size=3) | weird, st.sampled_from([["S0", "S1"], ["S0"], ["S1"]])),
         "target_lane": m(lanes, st.integers(0, 2)),
         "ego": m(weird, ego),
         "vd": m(numbers | weird, st.floats(0.0, 30.0)),
         "time_limit": m(numbers | weird, st.floats(0.1, 60.0)),
         "criterion": m(weird, st.just({"kind": "follow_lane", "after": 0.5}))},
        optional={"objects": m(weird | st.lists(weird, max_size=2), objects),
                  "step_length": m(numbers | weird, st.floats(0.05, 0.5))})


@FAST
@given(scenarios())
@example({"network": str(NET), "route": ["S0"], "target_lane": math.inf, "ego": {"lane": 0, "pos": 1.0, "v0": 0.0},
          "vd": 1.0, "time_limit": 1.0, "criterion": {"kind": "follow_lane"}})  # was: OverflowError
@example({"network": str(NET), "route": ["S0"], "ego": {"lane": 0, "pos": 1.0, "v0": 0.0}, "vd": 1.0,
          "time_limit": 1.0, "criterion": {"kind": "follow_lane"},
          "objects": [{"edge": "S0", "lane": -math.inf, "pos": 3.0}]})  # was: OverflowError
def test_scenario_validation_raises_only_sim_error(d):
    """Anything: a Scenario whose numbers are finite and in range, or one SimError line."""
    try:
        sc = from_dict(d, name="prop")
    except SimError as e:
        msg = str(e)
        assert msg and "\n" not in msg, repr(msg)
        return
    assert isinstance(sc, Scenario)
    assert all(math.isfinite(x) for x in (sc.ego_pos, sc.ego_lateral, sc.v0, sc.h0_deg, sc.vd, sc.time_limit,
                                          sc.step_length))
    assert sc.v0 >= 0 and sc.vd >= 0 and sc.time_limit > 0 and sc.step_length > 0
    assert sc.route in (("S0", "S1"), ("S0",), ("S1",)) and 0 <= sc.ego_lane < 3
    for o in sc.objects:
        assert o.edge in EDGES and 0 <= o.lane < 3 and 0 <= o.pos <= 200 and o.length > 0 and o.width > 0


@settings(max_examples=60, deadline=None)
@given(scenarios(bad=False))
def test_a_valid_scenario_builds(d):
    # the ego's box must not overlap an object's (sim.scenario.check_start): in its lane one whose centre is
    # more than 8 m from the ego box's (1.35 m ahead of the rear axle; half-lengths <= 2.25 + 5 m) cannot,
    # in another lane none can (widths <= 3 m on 3.5 m lanes, the ego's box within 0.3 m + 10 deg of its
    # lane's centre); positions along the road: S1 starts where S0's 200 m end
    along = {"S0": 0.0, "S1": 200.0}
    ego = d["ego"]
    at = along[d["route"][0]] + ego["pos"] + 1.35
    assume(all(o["lane"] != ego["lane"] or abs(along[o["edge"]] + o["pos"] - at) > 8.0 for o in d.get("objects", [])))
    sc = from_dict(d, name="prop")
    assert sc.v0 == d["ego"]["v0"] and sc.ego_pos == d["ego"]["pos"] and len(sc.objects) == len(d.get("objects", []))


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(EDGES), st.integers(-2, 4), st.floats(allow_nan=True, allow_infinity=True),
       st.floats(allow_nan=True, allow_infinity=True))
def test_ego_positions_and_speeds(edge, lane, pos, v0):
    """The ego's start alone: on the road and a finite v0 >= 0 builds, anything else is one SimError line."""
    d = {"network": str(NET), "route": [edge], "ego": {"lane": lane, "pos": pos, "v0": v0}, "vd": 5.0,
         "time_limit": 5.0, "criterion": {"kind": "follow_lane"}}
    length = float(load_network(NET).route([edge], 0).length)
    ok = 0 <= lane < 3 and math.isfinite(pos) and 0 <= pos <= length - 1e-3 and math.isfinite(v0) and v0 >= 0
    try:
        sc = from_dict(d)
    except SimError as e:
        assert "\n" not in str(e)
        assert not ok, str(e)
        return
    assert math.isfinite(pos) and math.isfinite(v0) and v0 >= 0 and 0 <= lane < 3
    assert sc.ego_pos == pos and sc.v0 == v0
