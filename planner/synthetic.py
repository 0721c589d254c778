"""Random synthetic scenes for unsupervised training and open-loop evaluation.

A road is a clothoid-like reference line (curvature ``k0 + k1 s``, in a
``p_turn`` share plus a sharp circular turn like a route through a junction) that is the
right road boundary; 1-4 lanes of individual widths lie to its left. The ego
stands at arc length 0 on a random lane with a lateral offset, a heading
relative to the road, and a speed; the target lane is its own or another one.
Static vehicles (several points each, along their length) stand on and between
lanes ahead; some scenes hold a red-light row of points across the road with
``vd = 0``. Everything is generated batched from one seeded generator.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
from torch import Tensor

from planner import geometry
from planner.config import PlannerConfig, SyntheticConfig
from planner.scene import BACK, Scene

_DS = 1.0          # reference-line sampling [m]
_S_MIN = -30.0     # reference line starts here (ego at s = 0) [m]
_S_MAX = 140.0
_MAX_LANES = 4
_ROW_SPACING = 1.5  # red-light row point spacing [m]
_HALF_CAR = 0.9     # half width of a static vehicle [m] (its points lie on its axis)
_CLOSE_SPEED = 3.0  # fastest start of a close scene (synthetic.p_close) and of an edge scene (p_edge) [m/s]
_EDGE_MIN_DEG = 45.0  # the smallest heading towards the edge of an edge scene (synthetic.p_edge)
_BLOCK_SPEED = 4.0    # fastest start of a blocked-lane scene (synthetic.p_block) [m/s]
_BLOCK_GAP = (8.0, 30.0)   # its bumper-to-bumper distance to the vehicle in the lane [m]
_BLOCK_VD = 5.0       # its slowest desired speed [m/s]

# What every synthetic scene shares (the distribution's knobs are planner.config.SyntheticConfig):
LANE_WIDTH_MIN = 2.8    # narrowest lane [m]: a narrow urban lane
LANE_WIDTH_MAX = 4.0    # widest lane [m]: a wide arterial or highway lane
MAX_SPEED = 15.0        # initial and desired speeds are drawn from [0, MAX_SPEED] [m/s]: urban speeds (54 km/h)
MAX_HEADING_DEG = 90.0  # largest |h0| from the road of a large-heading start [deg]: up to square across the road
TURN_MAX_DEG = 120.0    # largest angle of a junction-like turn (synthetic.p_turn) [deg]: past a right angle (min 30)
TURN_RADIUS_MIN = 5.0   # smallest radius of such a turn's inner road boundary [m]: a tight junction corner
TURN_RADIUS_MAX = 30.0  # largest radius of such a turn's inner road boundary [m]: a wide, fast corner
MAX_VEHICLES = 5        # static vehicles drawn per scene, each there with p 0.7: 15 points, within 20 object slots
MIN_GAP = 8.0           # vehicles ahead stand >= v0 * 1 s + this ahead of the rear axle [m]: a vehicle's rear
#                         point (1.5 m behind its centre) then stands >= 6.5 m ahead, clear of the ego's 3.6 m front
MAX_DISTRACTORS = 4     # parked distractors drawn per scene (synthetic.p_distractors), each there with p 0.7,
#                         half of them behind the ego, half beside the road
DISTRACTOR_BEHIND = 90.0  # in-lane distractors stand 6 m to this far behind the ego [m]: most of the closed
#                           loop's 100 m object range (planner.model.OBJECT_RANGE), where its k nearest cars also are
DISTRACTOR_FAR = 100.0    # half of them stand instead 70 m to this far ahead in the lane [m]: the outer 30 m of
#                           that range, where the closed loop first shows a vehicle (and the object fade works)
POINTS_PER_VEHICLE = 3  # object points per static vehicle, along its axis: every part of its box within ~1.3 m
#                         of one; the closed loop's layout (sim.observe.vehicle_points)
VEHICLE_LENGTH = 5.0    # static vehicle length [m]: SUMO's default passenger car


@dataclass(frozen=True)
class SceneInfo:
    """Per-scene facts the generator knows (for evaluation subsets). All ``(B,)``."""

    lanes: Tensor
    current_lane: Tensor
    target_lane: Tensor
    stop_row: Tensor           # bool
    blocked_ahead: Tensor      # bool: an object point in the target lane within 30 m ahead
    lane_width: Tensor         # target lane width [m]
    free_ahead: Tensor         # road distance to the first object point in the target lane ahead [m] (inf: none)


@dataclass(frozen=True)
class World:
    """The generator's road frame of a batch (the ego starts at the origin, road heading 0).

    ``center, left, right (B, S, 2)``: the target centerline and the road
    boundaries sampled every ``_DS`` m, equal stations at equal indices;
    ``objects (B, K, 2)`` with ``valid (B, K)``; ``vd (B,)`` [m/s].
    """

    center: Tensor
    left: Tensor
    right: Tensor
    objects: Tensor
    valid: Tensor
    vd: Tensor

    def __getitem__(self, idx) -> "World":
        """A sub-batch (like :meth:`planner.scene.Scene.__getitem__` with a slice)."""
        return World(**{f.name: getattr(self, f.name)[idx] for f in dataclasses.fields(self)})


def generate(count: int, seed: int, cfg: PlannerConfig, syn: SyntheticConfig) -> tuple[Scene, SceneInfo]:
    """``count`` scenes, reproducible from ``seed``."""
    scene, info, _ = generate_world(count, seed, cfg, syn)
    return scene, info


def scene_at(world: World, pose: Tensor, cfg: PlannerConfig) -> Scene:
    """The scene an ego at ``pose (B, 4) = [x, y, yaw, v]`` (road frame, rear axle) sees in ``world``.

    The same construction as the start scene: origin at the ego, +x along the
    target centerline's tangent at its point nearest the ego.
    """
    sc = cfg.scene
    d2 = (world.center - pose[:, None, :2]).square().sum(-1)
    i = d2.argmin(1)                                                        # (B,)
    # the tangent at point i: the segment ending there, whose heading is the road heading at i
    # (the reference line is the cumulative sum of unit steps along it), as at the start pose
    rows = torch.arange(len(i))
    i = i.clamp(min=1)
    tan = world.center[rows, i] - world.center[rows, i - 1]
    frame_yaw = torch.atan2(tan[:, 1], tan[:, 0])
    origin = pose[:, :2]
    polys = []
    for line in (world.center, world.left, world.right):
        start = geometry.arclength(line).gather(1, i[:, None])[:, 0] - BACK
        polys.append(geometry.to_frame(geometry.resample(line, sc.n_points, sc.spacing, start), origin, frame_yaw))
    objects, mask = nearest_k(geometry.to_frame(world.objects, origin, frame_yaw), world.valid, sc.k_objects)
    state = torch.stack((pose[:, 3], geometry.wrap_angle(pose[:, 2] - frame_yaw), world.vd), -1)
    return Scene(state, polys[0], polys[1], polys[2], objects, mask)


def generate_world(count: int, seed: int, cfg: PlannerConfig, syn: SyntheticConfig
                   ) -> tuple[Scene, SceneInfo, World]:
    """:func:`generate`, also returning the :class:`World` (to build scenes at other ego poses).

    The parts are drawn in a fixed order from one generator (road, ego, vehicles, distractors,
    the stop row): an option left at its off value draws nothing, so the scenes
    of earlier runs are reproduced."""
    g = torch.Generator().manual_seed(int(seed))
    b = count
    U = _uniform(b, g)
    r = _road(b, syn, g, U)
    lanes, widths, centers, road_width = r["lanes"], r["widths"], r["centers"], r["road_width"]
    e = _ego(b, syn, cfg, g, U, lanes, widths, centers, road_width)
    veh_s, veh_r, veh_on = _vehicles(b, syn, cfg, g, U, lanes, widths, centers, e)
    # distractors: what a closed loop's k nearest vehicles also hold -- parked cars behind
    # the ego, and cars on other streets beside the road -- that the plan must ignore
    # (drawn only when enabled, so p_distractors = 0 reproduces the scenes of earlier runs)
    if syn.p_distractors > 0:
        dis = _distractors(b, syn, g, U, lanes, centers, road_width)
        veh_s, veh_r, veh_on = (torch.cat(x, 1) for x in zip((veh_s, veh_r, veh_on), dis))
    ppv = POINTS_PER_VEHICLE
    along = torch.linspace(-1, 1, ppv) * (VEHICLE_LENGTH / 2 - 1.0)
    pts_s = (veh_s[..., None] + along).reshape(b, -1)
    pts_r = veh_r[..., None].expand(-1, -1, ppv).reshape(b, -1)
    pts_ok = veh_on[..., None].expand(-1, -1, ppv).reshape(b, -1)
    v0, vd = e["v0"], e["vd"]
    stop = torch.rand(b, generator=g) < syn.p_stop_row
    n_row = int(math.ceil(_MAX_LANES * LANE_WIDTH_MAX / _ROW_SPACING)) + 1
    # the row stands where a 2.5 m/s^2 stop is possible, so the stop is feasible
    row_s = (v0 * v0 / 5.0 + 6.0 + U(0.0, 40.0))[:, None].expand(b, n_row)
    row_r = 0.5 + _ROW_SPACING * torch.arange(n_row, dtype=torch.float32)[None].expand(b, n_row)
    row_ok = stop[:, None] & (row_r <= road_width[:, None] - 0.5 + 1e-6)
    vd = torch.where(stop, torch.zeros_like(vd), vd)

    obj_s = torch.cat((pts_s, row_s), 1)
    obj_r = torch.cat((pts_r, row_r), 1)
    obj_ok = torch.cat((pts_ok, row_ok), 1)
    obj_xy = _road_to_xy(obj_s, obj_r, r["ref"], r["theta"])

    return _to_ego_frame(b, cfg, r, e, obj_s, obj_r, obj_ok, obj_xy, vd, stop)


def _uniform(b: int, g: torch.Generator):
    def U(lo, hi, *shape):
        return lo + (hi - lo) * torch.rand(b, *shape, generator=g)
    return U


def _road(b: int, syn: SyntheticConfig, g: torch.Generator, U) -> dict[str, Tensor]:
    """Lanes, widths, lane centres [m] and the road's reference line ``ref (B, S, 2)``, heading ``theta``
    and ``normal``, the ego at index ``i0`` (heading 0 there)."""
    lanes = torch.randint(syn.lanes_min, syn.lanes_max + 1, (b,), generator=g)
    widths = U(LANE_WIDTH_MIN, LANE_WIDTH_MAX, _MAX_LANES)
    lane_ok = torch.arange(_MAX_LANES)[None] < lanes[:, None]
    widths = widths * lane_ok
    right_edge = torch.cumsum(widths, 1) - widths       # lateral offset of each lane's right edge
    centers = right_edge + widths / 2
    road_width = widths.sum(1)

    curved = torch.rand(b, generator=g) < 0.6
    k0 = U(-syn.max_curvature, syn.max_curvature) * curved
    k1 = U(-1, 1) * syn.max_curvature / (_S_MAX - _S_MIN) * curved
    s = torch.arange(_S_MIN, _S_MAX + _DS / 2, _DS)
    kappa = (k0[:, None] + k1[:, None] * s[None]).clamp(-syn.max_curvature, syn.max_curvature)
    if syn.p_turn > 0:  # drawn only when enabled, so p_turn = 0 reproduces earlier runs' scenes
        turn, kappa_turn = _turn_curvature(b, s, road_width, syn, g)
        kappa = torch.where(turn[:, None], kappa_turn, kappa)
    i0 = int(round(-_S_MIN / _DS))
    theta = torch.cumsum(kappa * _DS, 1)
    theta = theta - theta[:, i0:i0 + 1]                  # road heading 0 at the ego
    ref = torch.cumsum(torch.stack((torch.cos(theta), torch.sin(theta)), -1) * _DS, 1)
    ref = ref - ref[:, i0:i0 + 1]
    normal = torch.stack((-torch.sin(theta), torch.cos(theta)), -1)

    return {"lanes": lanes, "widths": widths, "centers": centers, "road_width": road_width, "ref": ref,
            "theta": theta, "normal": normal, "i0": i0}


def _ego(b: int, syn: SyntheticConfig, cfg: PlannerConfig, g: torch.Generator, U, lanes: Tensor, widths: Tensor,
         centers: Tensor, road_width: Tensor) -> dict:
    """The ego's lane, target lane, lateral position ``ego_r`` [m], heading, speeds, and which scenes
    are edge, close or blocked-lane ones (their lead gaps)."""
    edge = edge_left = close = close_gap = block = block_gap = None
    current = (torch.rand(b, generator=g) * lanes).long().clamp(max=_MAX_LANES - 1)
    # edge scenes: the outer lane on the side the ego faces (drawn only when enabled, as below)
    if syn.p_edge > 0:
        edge = torch.rand(b, generator=g) < syn.p_edge
        edge_left = torch.rand(b, generator=g) < 0.5
        current = torch.where(edge, torch.where(edge_left, lanes - 1, 0), current)
    other = (torch.rand(b, generator=g) * lanes).long()
    change = (torch.rand(b, generator=g) < 0.5) & (lanes > 1)
    target = torch.where(change, other, current)
    cur_w = widths.gather(1, current[:, None])[:, 0]
    lat = (0.15 * torch.randn(b, generator=g) * cur_w).clamp(-0.4, 0.4) * cur_w
    ego_r = centers.gather(1, current[:, None])[:, 0] + lat
    large = torch.rand(b, generator=g) < syn.p_large_heading
    h_small = (torch.randn(b, generator=g) * math.radians(7)).clamp(-math.radians(20), math.radians(20))
    h_large = U(-1, 1) * math.radians(MAX_HEADING_DEG)
    h0 = torch.where(large, h_large, h_small)
    v0 = U(0, MAX_SPEED)
    vd = torch.where(torch.rand(b, generator=g) < 0.3, (v0 + torch.randn(b, generator=g)).clamp(0, MAX_SPEED),
                     U(0, MAX_SPEED))
    # close scenes: slow, nearly aligned, a stopped car just ahead in the ego's lane (below). The
    # closed loop reaches this state by braking behind a car and then creeps into it, which fresh
    # starts at >= v0 + MIN_GAP never show (drawn only when enabled, as below)
    if syn.p_close > 0:
        close = torch.rand(b, generator=g) < syn.p_close
        v0 = torch.where(close, U(0.0, _CLOSE_SPEED), v0)
        h0 = torch.where(close, h_small, h0)
        close_gap = U(0.3, 6.0) + v0 * v0 / (2 * cfg.dynamics.max_accel)  # bumper to bumper
    # edge scenes: slow and turned towards the edge it stands near, where turning forwards leaves
    # the road and the cost's optimum backs up first; random starts almost never show it
    if syn.p_edge > 0:
        lo_deg = min(_EDGE_MIN_DEG, MAX_HEADING_DEG)
        mag = U(math.radians(lo_deg), math.radians(MAX_HEADING_DEG))
        h0 = torch.where(edge, torch.where(edge_left, mag, -mag), h0)
        v0 = torch.where(edge, U(0.0, _CLOSE_SPEED), v0)
        reach_left, reach_right = _reach(h0, cfg)
        gap = U(0.2, 1.5)
        ego_r = torch.where(edge, torch.where(edge_left, road_width - reach_left - gap, reach_right + gap), ego_r)
        if syn.p_close > 0:
            close = close & ~edge
    # blocked-lane scenes: slow on the target lane of a multi-lane road, a stopped car 8-30 m
    # ahead in it. A re-planning loop that brakes behind a car it could pass reaches this state
    # and stays (around_object); where the cost's optimum passes, the network stopped in most
    # (README "Training", stop 38; drawn only when enabled, as above)
    if syn.p_block > 0:
        block = (torch.rand(b, generator=g) < syn.p_block) & (lanes > 1)
        if syn.p_edge > 0:
            block = block & ~edge
        if syn.p_close > 0:
            close = close & ~block
        v0 = torch.where(block, U(0.0, _BLOCK_SPEED), v0)
        h0 = torch.where(block, h_small, h0)
        vd = torch.where(block, U(_BLOCK_VD, max(MAX_SPEED, _BLOCK_VD)), vd)
        target = torch.where(block, current, target)
        block_gap = U(*_BLOCK_GAP)
    # the ego sits at s = 0 (road heading 0 there): its pose is (0, r) in this road frame,
    # and the target centerline's tangent at the nearest point is the road heading, 0.
    ego_r = _keep_box_on_road(ego_r, h0, road_width, cfg)
    ego_xy = torch.stack((torch.zeros(b), ego_r), -1)

    return {"current": current, "target": target, "ego_r": ego_r, "ego_xy": ego_xy, "h0": h0, "h_small": h_small,
            "large": large, "v0": v0, "vd": vd, "close": close, "close_gap": close_gap, "edge": edge,
            "block": block, "block_gap": block_gap}


def _vehicles(b: int, syn: SyntheticConfig, cfg: PlannerConfig, g: torch.Generator, U, lanes: Tensor,
              widths: Tensor, centers: Tensor, e: dict) -> tuple[Tensor, Tensor, Tensor]:
    """The vehicles on the road: arc length ``s``, lateral ``r`` [m] and whether each is there, ``(B, nv)``."""
    v0, target, current = e["v0"], e["target"], e["current"]
    close, close_gap, block, block_gap = e["close"], e["close_gap"], e["block"], e["block_gap"]
    nv = MAX_VEHICLES
    veh_on = (torch.rand(b, nv, generator=g) < 0.7) & (torch.rand(b, 1, generator=g) < syn.p_objects)
    # no vehicle closer than the ego can react to at v0 (1 s plus a margin)
    veh_s = (v0[:, None] + MIN_GAP).clamp_min(MIN_GAP) + U(0.0, 55.0, nv)
    veh_lane = (torch.rand(b, nv, generator=g) * lanes[:, None]).long()
    # bias towards the target lane, where objects matter most
    veh_lane = torch.where(torch.rand(b, nv, generator=g) < 0.4, target[:, None].expand(b, nv), veh_lane)
    between = torch.rand(b, nv, generator=g) < 0.2
    veh_w = widths.gather(1, veh_lane)
    side = torch.sign(torch.randn(b, nv, generator=g))
    wobble = 0.1 * torch.randn(b, nv, generator=g)  # of the lane width
    # scenes whose vehicles all stand in the other lanes: otherwise rare (a vehicle is drawn into
    # the target lane 40 % of the time), and the network braked, even backed up, for any vehicle
    # ahead, also one two lanes over (README "Training"; drawn only when enabled, as below)
    if syn.p_clear_target > 0:
        clear = (torch.rand(b, generator=g) < syn.p_clear_target) & (lanes > 1)
        shift = 1 + (torch.rand(b, nv, generator=g) * (lanes[:, None] - 1)).long()
        clear_lane = (target[:, None] + shift) % lanes[:, None].clamp_min(1)
        veh_lane = torch.where(clear[:, None], clear_lane, veh_lane)
        veh_w = widths.gather(1, veh_lane)
        # a vehicle between lanes straddles the line away from the target lane
        side = torch.where(clear[:, None], torch.sign(veh_lane - target[:, None]).float(), side)
    if syn.p_close > 0 or syn.p_block > 0:
        # the lead vehicle of a close or a blocked-lane scene, lead_gap ahead of the front bumper
        lead = torch.zeros(b, dtype=torch.bool)
        lead_gap = torch.zeros(b)
        if syn.p_close > 0:
            lead, lead_gap = close, torch.where(close, close_gap, lead_gap)
        if syn.p_block > 0:
            lead, lead_gap = lead | block, torch.where(block, block_gap, lead_gap)
        near_s = cfg.vehicle.front_offset + lead_gap + VEHICLE_LENGTH / 2  # its centre
        first = torch.zeros_like(veh_on)
        first[:, 0] = lead
        veh_on = veh_on | first
        # the other vehicles of that lane queue beyond it instead of overlapping it
        behind_it = lead[:, None] & ~first & (veh_lane == current[:, None])
        veh_s = torch.where(behind_it, veh_s + (near_s + VEHICLE_LENGTH)[:, None], veh_s)
        veh_s = torch.where(first, near_s[:, None], veh_s)
        veh_lane = torch.where(first, current[:, None], veh_lane)
        veh_w = widths.gather(1, veh_lane)
        between = between & ~first
    veh_r = centers.gather(1, veh_lane) + torch.where(between, side / 2, wobble) * veh_w
    veh_r = centers.gather(1, veh_lane) + torch.where(between, side / 2, wobble) * veh_w
    return veh_s, veh_r, veh_on


def _distractors(b: int, syn: SyntheticConfig, g: torch.Generator, U, lanes: Tensor, centers: Tensor,
                 road_width: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Parked cars behind the ego (or, half of those, far ahead in its lane) and cars beside the road:
    ``(s, r, on)``, each ``(B, MAX_DISTRACTORS)``."""
    nd = MAX_DISTRACTORS
    dis_on = (torch.rand(b, nd, generator=g) < 0.7) & (torch.rand(b, 1, generator=g) < syn.p_distractors)
    dis_behind = torch.rand(b, nd, generator=g) < 0.5
    dis_lane = (torch.rand(b, nd, generator=g) * lanes[:, None]).long()
    side = torch.rand(b, nd, generator=g) < 0.5
    off = U(2.5, 25.0, nd)
    dis_r = torch.where(dis_behind, centers.gather(1, dis_lane),
                        torch.where(side, road_width[:, None] + off, -off))
    dis_s = torch.where(dis_behind, U(-DISTRACTOR_BEHIND, -6.0, nd), U(-28.0, 100.0, nd))
    far = dis_behind & (torch.rand(b, nd, generator=g) < 0.5)
    dis_s = torch.where(far, U(70.0, DISTRACTOR_FAR, nd), dis_s)
    return dis_s, dis_r, dis_on


def _to_ego_frame(b: int, cfg: PlannerConfig, r: dict, e: dict, obj_s: Tensor, obj_r: Tensor, obj_ok: Tensor,
                  obj_xy: Tensor, vd: Tensor, stop: Tensor) -> tuple[Scene, SceneInfo, World]:
    """The Scene in the ego's start frame, its SceneInfo, and the World (the road frame at the start pose)."""
    ref, normal, i0, centers, widths = r["ref"], r["normal"], r["i0"], r["centers"], r["widths"]
    road_width, lanes = r["road_width"], r["lanes"]
    current, target, ego_xy, v0, h0 = e["current"], e["target"], e["ego_xy"], e["v0"], e["h0"]

    def offset_line(rr: Tensor) -> Tensor:               # rr: (B,) lateral offset -> (B, S, 2)
        return ref + rr[:, None, None] * normal

    origin = ego_xy
    frame_yaw = torch.zeros(b)
    center_w = offset_line(centers.gather(1, target[:, None])[:, 0])
    left_w = offset_line(road_width)
    right_w = offset_line(torch.zeros(b))
    sc = cfg.scene
    polys = []
    for line in (center_w, left_w, right_w):
        start = geometry.arclength(line)[:, i0] - BACK
        polys.append(geometry.to_frame(geometry.resample(line, sc.n_points, sc.spacing, start), origin, frame_yaw))
    obj_ego = geometry.to_frame(obj_xy, origin, frame_yaw)
    objects, mask = nearest_k(obj_ego, obj_ok, sc.k_objects)

    state = torch.stack((v0, h0, vd), -1)
    scene = Scene(state, polys[0], polys[1], polys[2], objects, mask)
    # the road frame shifted to the start pose, so that world and start ego frame coincide
    world = World(center_w - origin[:, None], left_w - origin[:, None], right_w - origin[:, None],
                  obj_xy - origin[:, None], obj_ok, vd)

    tgt_r = centers.gather(1, target[:, None])
    tgt_w = widths.gather(1, target[:, None])
    in_lane = (obj_r - tgt_r).abs() < tgt_w / 2 + 1.0
    ahead = obj_ok & in_lane & (obj_s > 0.0)
    free = torch.where(ahead, obj_s, torch.full_like(obj_s, math.inf)).amin(1)  # the row's slots always exist
    info = SceneInfo(lanes, current, target, stop, free < 30.0, tgt_w[:, 0], free)
    return scene, info, world




def _turn_curvature(b: int, s: Tensor, road_width: Tensor, syn: SyntheticConfig, g: torch.Generator
                    ) -> tuple[Tensor, Tensor]:
    """Which roads turn like a route through a junction (``(B,)`` bool, a ``p_turn`` share) and their
    curvature ``(B, S) [1/m]``: straight, a circular arc of 30..``TURN_MAX_DEG`` degrees, left or right, starting
    5 m behind to 50 m ahead of the ego. Its radius is drawn for the *inner*
    boundary (``TURN_RADIUS_MIN..MAX``): the reference line is the right
    boundary, so a left turn's reference radius adds the road width. Straight
    before and after, so that the inner boundary never folds over.
    """
    on = torch.rand(b, generator=g) < syn.p_turn
    left = torch.rand(b, generator=g) < 0.5
    angle = math.radians(30.0) + torch.rand(b, generator=g) * math.radians(TURN_MAX_DEG - 30.0)
    inner = TURN_RADIUS_MIN + torch.rand(b, generator=g) * (TURN_RADIUS_MAX - TURN_RADIUS_MIN)
    radius = inner + torch.where(left, road_width, torch.zeros_like(road_width))
    start = -5.0 + 55.0 * torch.rand(b, generator=g)
    end = start + angle * radius
    sign = torch.where(left, 1.0, -1.0)
    within = (s[None] >= start[:, None]) & (s[None] < end[:, None])
    return on, within * (sign / radius)[:, None]


def _reach(h: Tensor, cfg: PlannerConfig) -> tuple[Tensor, Tensor]:
    """How far the ego box reaches left and right of its rear axle at heading ``h (B,)`` [rad] from the road. [m]

    A car turned across the road reaches ``front_offset * sin h`` to one side
    and ``rear_overhang * sin h`` to the other, plus its half width."""
    veh = cfg.vehicle
    sn, hw = torch.sin(h), veh.width / 2 * torch.cos(h).abs()
    return (torch.maximum(veh.front_offset * sn, -veh.rear_overhang * sn) + hw,
            torch.maximum(-veh.front_offset * sn, veh.rear_overhang * sn) + hw)


def _keep_box_on_road(r: Tensor, h: Tensor, width: Tensor, cfg: PlannerConfig, margin: float = 0.2) -> Tensor:
    """Shift the ego laterally so its whole box starts on the road (where the road is wide enough,
    :func:`_reach`). ``(B,)`` tensors [m, rad]."""
    reach_left, reach_right = _reach(h, cfg)
    lo = reach_right + margin
    hi = width - reach_left - margin
    return torch.where(lo <= hi, torch.minimum(torch.maximum(r, lo), hi), r)


def nearest_k(points: Tensor, valid: Tensor, k: int) -> tuple[Tensor, Tensor]:
    """Keep the ``k`` valid points nearest the origin, invalid slots zeroed.

    ``points: (B, M, 2)``, ``valid: (B, M)`` -> ``(B, k, 2)``, ``(B, k)`` bool.
    """
    b, m = valid.shape
    if m < k:
        points = torch.cat((points, torch.zeros(b, k - m, 2)), 1)
        valid = torch.cat((valid, torch.zeros(b, k - m, dtype=torch.bool)), 1)
    d = torch.linalg.vector_norm(points, dim=-1).masked_fill(~valid, math.inf)
    idx = d.topk(k, dim=1, largest=False).indices
    mask = valid.gather(1, idx)
    pts = points.gather(1, idx[..., None].expand(b, k, 2)) * mask[..., None]
    return pts, mask


def _road_to_xy(s: Tensor, r: Tensor, ref: Tensor, theta: Tensor) -> Tensor:
    """Road coordinates (arc length ``s`` [m] from the ego, lateral ``r`` [m]) to road-frame xy. ``(B, M)``."""
    pos = (s - _S_MIN) / _DS
    i = pos.floor().long().clamp(0, ref.shape[1] - 2)
    f = (pos - i)[..., None]
    base = ref.gather(1, i[..., None].expand(*i.shape, 2)) * (1 - f) + ref.gather(
        1, (i + 1)[..., None].expand(*i.shape, 2)) * f
    th = theta.gather(1, i)
    return base + r[..., None] * torch.stack((-torch.sin(th), torch.cos(th)), -1)
