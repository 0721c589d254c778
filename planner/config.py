"""Configuration: frozen dataclasses with named presets.

Every field carries its help text in ``metadata["help"]``; the CLI (``sim/cli.py``)
is generated from these, and every run writes the resolved configuration as
JSON so it can be rerun exactly (:func:`to_dict` / :func:`from_dict`).

Presets:
- ``paper``: the paper's training recipe (Adam, lr 1e-5, 500 epochs, raw summed
  cost, midpoint cross-track error).
- ``default``: the shipped model's recipe, one run from scratch on a 2-core CPU
  (docs/training.md): larger lr with a cosine schedule, gradient clipping,
  log-cost loss with a closed-loop unroll, exact cross-track error, the
  feedback recurrence, the reverse gear added after the last epoch.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any


def fld(default: Any, help: str, **kw: Any) -> Any:
    """A dataclass field with a help string (used by the generated CLI)."""
    return field(default=default, metadata={"help": help, **kw})


class ConfigError(ValueError):
    """A configuration value is out of range or unknown."""


@dataclass(frozen=True)
class VehicleConfig:
    """The ego vehicle's box and wheelbase."""

    length: float = fld(4.5, "ego box length [m]")
    width: float = fld(1.8, "ego box width [m]")
    wheelbase: float = fld(2.7, "bicycle wheelbase [m]")
    rear_overhang: float = fld(0.9, "rear bumper to rear axle [m]; the ego reference point is the rear-axle centre")

    @property
    def center_offset(self) -> float:
        """Distance from the reference point (rear axle) forward to the box centre [m]."""
        return self.length / 2.0 - self.rear_overhang

    @property
    def front_offset(self) -> float:
        """Distance from the reference point forward to the front bumper [m]."""
        return self.length - self.rear_overhang

    def validate(self) -> None:
        _positive(self, "length", "width", "wheelbase")
        if not 0.0 <= self.rear_overhang < self.length:
            raise ConfigError(f"vehicle.rear_overhang={self.rear_overhang} must be in [0, length)")


@dataclass(frozen=True)
class SceneConfig:
    """The scene the network sees: polyline sampling and object slots.

    What the SUMO observation adds, its centerline smoothing and blocked-road cap, is
    sim.observe.ObserveConfig; where the polylines start, planner.scene.BACK."""

    n_points: int = fld(20, "points per polyline (centerline, left, right)")
    spacing: float = fld(5.0, "arc-length spacing of polyline points [m] (from planner.scene.BACK behind the "
                              "ego)")
    k_objects: int = fld(20, "object slots (nearest k object points)")

    def validate(self) -> None:
        if self.n_points < 2:
            raise ConfigError(f"scene.n_points={self.n_points} must be >= 2")
        if self.k_objects < 1:
            raise ConfigError(f"scene.k_objects={self.k_objects} must be >= 1")
        _positive(self, "spacing")


@dataclass(frozen=True)
class DynamicsConfig:
    """The kinematic bicycle the plans are rolled out with (planner.dynamics): step, horizon and limits."""

    dt: float = fld(0.2, "planning step [s]")
    horizon: int = fld(30, "planned steps T")
    max_accel: float = fld(3.0, "acceleration limit [m/s^2]; control a in [-1,1] is scaled by it (the steering "
                                "limit and the speed clamp: planner.dynamics.MAX_STEER_DEG, MAX_SPEED)")

    def validate(self) -> None:
        _positive(self, "dt", "horizon", "max_accel")


@dataclass(frozen=True)
class CostConfig:
    """The plan cost: term weights, their per-step weighting and the penalties' shapes."""

    alpha: float = fld(15.0, "cross-track weight")
    beta: float = fld(9.0, "heading-error weight")
    gamma: float = fld(11.0, "speed-error weight")
    mu: float = fld(100.0, "collision weight")
    rho: float = fld(30.0, "boundary weight (paper: 2*alpha)")
    cte: str = fld("exact", "cross-track error: midpoint (paper) or exact (point-to-segment)",
                   choices=("midpoint", "exact"))
    time_weighting: bool = fld(True, "weight step t by t (paper); off: uniform weights")
    boundary_weighting: str = fld("t", "per-step weight of the boundary term: t (as the paper's other terms) or "
                                       "flat (T at every step: leaving the road now costs what it costs at the "
                                       "horizon's end, since a receding-horizon loop executes the first step)",
                                  choices=("t", "flat"))
    collision_weighting: str = fld("t", "per-step weight of the collision term: t, or flat (T at every step: "
                                        "nearing a vehicle now costs what it costs at the horizon's end, so a "
                                        "re-planning loop cannot keep putting the stop off)",
                                   choices=("t", "flat"))
    collision_radius: float = fld(5.0, "d0 in exp((d0 - d) / s) [m]")
    collision_scale: float = fld(1.0, "s in exp((d0 - d) / s) [m] (paper: 1)")
    boundary_margin: float = fld(0.25, "extra clearance beyond the half width before the boundary term rises [m]")
    abs_smoothing: float = fld(1e-3, "e of the smooth |x| = sqrt(x^2 + e^2) - e in the cross-track, heading and "
                                      "speed terms [m, rad, m/s]")

    def validate(self) -> None:
        if self.cte not in ("midpoint", "exact"):
            raise ConfigError(f"cost.cte={self.cte!r}: expected midpoint or exact")
        if not self.collision_scale > 0:
            raise ConfigError(f"cost.collision_scale={self.collision_scale} must be > 0")
        for name in ("boundary_weighting", "collision_weighting"):
            if getattr(self, name) not in ("t", "flat"):
                raise ConfigError(f"cost.{name}={getattr(self, name)!r}: expected t or flat")
        _positive(self, "abs_smoothing")
        _nonnegative(self, "alpha", "beta", "gamma", "mu", "rho", "boundary_margin")


@dataclass(frozen=True)
class ModelConfig:
    """The network: widths, object inputs, the feedback recurrence, hypotheses and the reverse gear."""

    hidden: int = fld(64, "RNN hidden size (the polyline MLP's width: planner.model.POLY_EMBED)")
    obj_embed: int = fld(64, "object MLP width")
    object_fade: float = fld(0.0, "object points fade into the network's input over this distance inside "
                                  "the object range (planner.model.OBJECT_RANGE; weight 0 there, 1 this much "
                                  "nearer) [m]; 0: a hard cut, where a first vehicle entering range jumps the "
                                  "input")
    object_lane: bool = fld(False, "each object point's input also holds its signed offsets from the target "
                                   "centerline and both boundaries (tanh over 4 m): whether a vehicle stands in "
                                   "the lane to follow or one lane over is then one input, not a relation the "
                                   "max-pooled encoding has to rebuild (the paper's MLP sees positions only)")
    feedback: bool = fld(False, "closed-loop recurrence: each RNN step also sees the pose its own controls have "
                                "reached so far, relative to the target centerline, the boundaries and the nearest "
                                "object (the paper's RNN sees only the scene encoding)")
    hypotheses: int = fld(1, "plans the network proposes per scene, each from its own learned offsets of the "
                             "RNN's initial state (and, with feedback, of its input), zero to start with (so a "
                             "network grown from a one-plan checkpoint plans as it did: planner.grow); the plan "
                             "is the one the network's own cost rates cheapest (1: the paper's single plan)")
    reverse_hypotheses: int = fld(0, "of the K hypotheses, the last this many plan their first few controls "
                                     "(planner.model.REVERSE_STEPS) in reverse gear: the network's acceleration "
                                     "and steering both negated, the same turn of the heading driven backwards. "
                                     "Backing up from standstill lies across a ridge of the cost that the plan's "
                                     "gradient does not cross (at v = 0 steering turns nothing); the gear is chosen "
                                     "by comparing costs instead (README \"The planner\"); it engages only near "
                                     "standstill and is chosen only by a margin (planner.model.REVERSE_SPEED, "
                                     "REVERSE_MARGIN)")

    def validate(self) -> None:
        """(The object fade's bound, the object range, is checked by planner.model.check_config.)"""
        _positive(self, "hidden", "obj_embed", "hypotheses")
        _nonnegative(self, "reverse_hypotheses", "object_fade")
        if not self.reverse_hypotheses < self.hypotheses:
            raise ConfigError(f"model.reverse_hypotheses={self.reverse_hypotheses} must be below "
                              f"model.hypotheses={self.hypotheses} (the first hypothesis drives forward)")


@dataclass(frozen=True)
class PlannerConfig:
    """Everything needed to rebuild a planner network and its cost."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    cost: CostConfig = field(default_factory=CostConfig)
    model: ModelConfig = field(default_factory=ModelConfig)

    def validate(self) -> None:
        """(What depends on the network's constants is checked by planner.model.check_config.)"""
        for part in (self.scene, self.vehicle, self.dynamics, self.cost, self.model):
            part.validate()


@dataclass(frozen=True)
class SyntheticConfig:
    """The distribution of synthetic training scenes: roads, turns, starts and static vehicles.

    What every scene shares (lane widths, speeds, the turns' shape, vehicle counts and sizes) is fixed
    in :mod:`planner.synthetic` (``LANE_WIDTH_MIN`` and the constants beside it)."""

    lanes_min: int = fld(1, "fewest lanes per road")
    lanes_max: int = fld(4, "most lanes per road")
    max_curvature: float = fld(0.02, "largest |curvature| of a road [1/m]")
    p_turn: float = fld(0.0, "share of scenes whose road turns sharply ahead, like a route through a junction "
                             "(its angle and radius: planner.synthetic.TURN_MAX_DEG, TURN_RADIUS_MIN, "
                             "TURN_RADIUS_MAX)")
    p_large_heading: float = fld(0.25, "share of scenes with |h0| drawn up to planner.synthetic."
                                       "MAX_HEADING_DEG (the rest within 20 deg)")
    p_stop_row: float = fld(0.12, "share of scenes with a red-light row across the road and vd = 0")
    p_objects: float = fld(0.6, "share of scenes with static vehicles (up to planner.synthetic.MAX_VEHICLES)")
    p_distractors: float = fld(0.0, "share of scenes with parked vehicles that cannot block the plan: behind "
                                    "the ego, far ahead in its lane or off the road (up to planner.synthetic."
                                    "MAX_DISTRACTORS; where: DISTRACTOR_BEHIND, DISTRACTOR_FAR)")
    p_clear_target: float = fld(0.0, "share of multi-lane scenes whose static vehicles all stand in lanes other "
                                      "than the target lane (otherwise rare; the network braked for vehicles in "
                                      "other lanes)")
    p_close: float = fld(0.0, "share of scenes that start slow (0-3 m/s, |h0| <= 20 deg) close behind a vehicle in "
                              "the ego's lane: its rear 0.3-6 m plus the stopping distance ahead of the front "
                              "bumper; the closed loop crept there into stopped cars")
    p_block: float = fld(0.0, "share of multi-lane scenes that start slow (0-4 m/s, |h0| <= 20 deg, vd >= 5 m/s) on "
                              "the target lane with a stopped vehicle in it 8-30 m ahead of the front bumper: "
                              "where a loop that braked behind a car it could pass stands (around_object); "
                              "a p_stop_row share of them also get a red-light row and vd = 0")
    p_edge: float = fld(0.0, "share of scenes that start slow (0-3 m/s) turned towards a road edge (45 deg up to "
                             "planner.synthetic.MAX_HEADING_DEG), in the outer lane on that side, the box 0.2-1.5 m "
                             "from that edge: the states where only backing up first stays on the road "
                             "(reverse_then_forward)")

    def validate(self) -> None:
        if not 1 <= self.lanes_min <= self.lanes_max:
            raise ConfigError(f"synthetic lanes range [{self.lanes_min}, {self.lanes_max}] is invalid")
        for name in ("p_turn", "p_large_heading", "p_stop_row", "p_objects", "p_distractors",
                     "p_clear_target", "p_close", "p_edge", "p_block"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"synthetic.{name}={getattr(self, name)} must be in [0, 1]")


@dataclass(frozen=True)
class TrainConfig:
    """The optimisation: learning rate, loss, batches, the closed-loop unroll and the reverse gear."""

    lr: float = fld(3e-3, "Adam learning rate")
    lr_schedule: str = fld("cosine", "constant or cosine (to planner.train.LR_MIN at the last epoch)",
                           choices=("constant", "cosine"))
    epochs: int = fld(100, "epochs")
    steps_per_epoch: int = fld(100, "optimizer steps per epoch (fresh synthetic scenes each step)")
    batch_size: int = fld(512, "scenes per step")
    grad_clip: float = fld(1.0, "gradient-norm clip (0: off)")
    loss: str = fld("log", "training loss: sum (paper: mean of the summed cost) or log (mean log cost, scale-free)",
                    choices=("sum", "log"))
    seed: int = fld(0, "seed for weights and scenes")
    threads: int = fld(2, "torch threads")
    scene_files: tuple = fld((), "Scene files (rnnplan scenes) mixed into every batch; set with --scenes", cli=False)
    real_fraction: float = fld(0.5, "share of each batch drawn from scene_files (ignored without them)")
    unroll_steps: int = fld(0, "closed-loop unroll: the loss also counts the plans made after executing the "
                                  "previous plan's first control for the loop's step, this many times, on the first "
                                  "scenes of each batch (planner.unroll; planner.train.UNROLL_DT, UNROLL_BATCH); "
                                  "0: off")
    init: str = fld("", "start from this planner checkpoint's weights (its planner config must equal this run's, except "
                        "the cost, dynamics.dt, the object fade, object_lane on, and more hypotheses: "
                        "planner.grow); empty: random", metavar="PATH")
    compile: bool = fld(False, "compile the training loss's cost and (feedback net) the recurrence's step with "
                               "torch.compile (~2x faster here; ~1 min to compile at the first step, then cached; "
                               "results equal to float rounding, not bit for bit)")
    reverse_gear: bool = fld(False, "after the last epoch, model.pt gains the reverse gear (planner.grow.grown: one "
                                    "more hypothesis, a copy of the trained plan driven in reverse gear for its "
                                    "first steps (planner.model.REVERSE_STEPS), chosen by cost; no weights added, "
                                    "none trained); the network as trained is kept as trained.pt")

    def validate(self) -> None:
        _positive(self, "lr", "epochs", "steps_per_epoch", "batch_size", "threads")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ConfigError(f"train.lr_schedule={self.lr_schedule!r}: expected constant or cosine")
        if self.loss not in ("sum", "log"):
            raise ConfigError(f"train.loss={self.loss!r}: expected sum or log")
        if not 0.0 <= self.real_fraction <= 1.0:
            raise ConfigError(f"train.real_fraction={self.real_fraction} must be in [0, 1]")
        _nonnegative(self, "unroll_steps")


@dataclass(frozen=True)
class TrainRunConfig:
    """A whole training run: planner, scene distribution, optimisation."""

    preset: str = fld("default", "preset this run started from")
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    synthetic: SyntheticConfig = field(default_factory=SyntheticConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def validate(self) -> None:
        self.planner.validate()
        self.synthetic.validate()
        self.train.validate()
        if self.train.reverse_gear and self.planner.model.reverse_hypotheses:
            raise ConfigError("train.reverse_gear adds the reverse gear after training: planner.model."
                              f"reverse_hypotheses must then be 0, not {self.planner.model.reverse_hypotheses}")


def _positive(obj: Any, *names: str) -> None:
    section = type(obj).__name__.replace("Config", "").lower()
    for name in names:
        value = getattr(obj, name)
        if not value > 0:
            raise ConfigError(f"{section}.{name}={value} must be > 0")


def _nonnegative(obj: Any, *names: str) -> None:
    """:func:`_positive`'s twin for ``>= 0`` (NaN refused too)."""
    section = type(obj).__name__.replace("Config", "").lower()
    for name in names:
        value = getattr(obj, name)
        if not value >= 0:
            raise ConfigError(f"{section}.{name}={value} must be >= 0")


PRESETS: dict[str, TrainRunConfig] = {
    # The shipped model's recipe, one run from scratch (make model; 38 min here): 40 epochs, the reverse
    # gear added after the last (docs/training.md; what each choice measured: docs/history.md).
    # - A sharper collision barrier than the paper's exp(5 - d): exp((1.5 - d) / 0.5) with d measured to the
    #   ego box. With the paper's form, driving past a vehicle one lane over (2.6 m from the box) costs more
    #   per step than standing still short of it (11 * vd), so both the optimiser and the network stop for good.
    # - rho 400 and flat weights keep contact and leaving the road as costly at the horizon's end as at its
    #   start: a receding-horizon loop executes the first step, so a plan may not put them off.
    # - The feedback recurrence (each step sees the pose its controls reached), lane-relative object inputs
    #   faded in over the range's outer 30 m.
    # - Scenes: a quarter turn sharply ahead (as routes through junctions do); parked distractors, close,
    #   blocked-lane and edge starts (the states the closed loop reaches).
    # - The loss: the plan's log cost plus a 10-step closed-loop unroll at the loop's 0.1 s on 128 scenes of
    #   each batch.
    "default": TrainRunConfig(
        preset="default",
        planner=PlannerConfig(
            cost=CostConfig(collision_radius=1.5, collision_scale=0.5, rho=400.0,
                            boundary_weighting="flat", collision_weighting="flat"),
            model=ModelConfig(feedback=True, obj_embed=128, object_lane=True, object_fade=30.0)),
        synthetic=SyntheticConfig(p_turn=0.25, p_distractors=0.5, p_clear_target=0.4, p_close=0.2, p_edge=0.15,
                                  p_block=0.3),
        train=TrainConfig(epochs=40, lr=2e-3, seed=301, compile=True, unroll_steps=10, batch_size=512, threads=2,
                          reverse_gear=True)),
    "paper": TrainRunConfig(
        preset="paper",
        planner=PlannerConfig(cost=CostConfig(cte="midpoint", collision_radius=5.0)),
        train=TrainConfig(lr=1e-5, lr_schedule="constant", epochs=500, grad_clip=0.0, loss="sum"),
    ),
}


def preset(name: str) -> TrainRunConfig:
    """The named preset; raises ConfigError listing the known names."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; known: {', '.join(sorted(PRESETS))}")
    return PRESETS[name]


def to_dict(cfg: Any) -> dict:
    return dataclasses.asdict(cfg)


@dataclass(frozen=True)
class Earlier:
    """A :data:`REMOVED` entry of a training-only option (``train.*``, ``synthetic.*``, an initialisation) that
    stored configs hold
    at more values than one: ``now``, what every run does now, and ``earlier``, values older runs had. The
    option does nothing where the field ``idle[0]`` of its section holds ``idle[1]`` (the distractors'
    places without distractors, say): there an earlier value is the same run. Elsewhere a config holding one
    loads as the record of the run it trained (its checkpoint plans as its weights say: the option never
    reached the planner), but it no longer describes a run that can go on: :func:`from_dict` with
    ``earlier=False`` (``train --resume``) refuses it."""

    now: Any
    earlier: tuple
    idle: tuple[str, Any]


# Options removed (docs/history.md, "Options removed"): those measured and rejected, and those fixed as
# module constants (the same value in every preset and the shipped model). A saved config (a checkpoint,
# a run's config.json) that still names one loads while it holds the value every run now has (or, for an
# Earlier entry, one that older runs were trained with)
REMOVED: dict[str, dict[str, Any]] = {
    # planner.scene.BACK; the SUMO observation's rules, now sim.observe.ObserveConfig (every stored config
    # holds its defaults; an ablation sets them per planner, sim.planners.ABLATIONS)
    "SceneConfig": {"back": 5.0, "blocked_decel": 2.0, "center_smoothing": 5.0},
    "CostConfig": {"speed_weighting": "t", "stop_lookahead": 0, "stop_decel": 3.0, "boundary": "hinge",
                   "boundary_scale": 0.25},
    # planner.dynamics: MAX_STEER_DEG, MAX_SPEED (the model is the bicycle)
    "DynamicsConfig": {"max_steer_deg": 40.0, "max_speed": 20.0, "model": "bicycle"},
    # planner.model: POS_SCALE, SPEED_SCALE, OBJECT_RANGE, REVERSE_STEPS, REVERSE_SPEED, REVERSE_MARGIN,
    # POLY_EMBED (the recurrent cell is a GRU)
    "ModelConfig": {"rnn": "gru", "pos_scale": 20.0, "speed_scale": 10.0, "object_range": 100.0,
                    "reverse_steps": 3, "reverse_speed": 0.5, "reverse_margin": 0.2, "poly_embed": 128,
                    # hypotheses start at zero offsets; 0.5, the std a one-plan run's config held, drew the
                    # offsets of the learned hypotheses that were not kept (an initialisation: a loaded
                    # network's offsets are its weights)
                    "hypothesis_spread": Earlier(0.0, (0.5,), ("hypotheses", 1))},
    # planner.synthetic (the constant of each name in capitals)
    "SyntheticConfig": {"p_alongside": 0.0, "lane_width_min": 2.8, "lane_width_max": 4.0, "max_speed": 15.0,
                        "max_heading_deg": 90.0, "turn_max_deg": 120.0, "turn_radius_min": 5.0,
                        "turn_radius_max": 30.0, "max_vehicles": 5, "min_gap": 8.0, "max_distractors": 4,
                        "points_per_vehicle": 3, "vehicle_length": 5.0,
                        # (the dataclass's 28 and 0: the paper preset has no distractors)
                        "distractor_behind": Earlier(90.0, (28.0,), ("p_distractors", 0.0)),
                        "distractor_far": Earlier(100.0, (0.0,), ("p_distractors", 0.0))},
    # planner.train: CHECKPOINT_EVERY, EVAL_SCENES, LR_MIN, UNROLL_DT, UNROLL_BATCH
    "TrainConfig": {"checkpoint_every": 5, "eval_scenes": 512,
                    "lr_min": Earlier(1e-5, (5e-5,), ("lr_schedule", "constant")),
                    "unroll_dt": Earlier(0.1, (0.25, 0.5), ("unroll_steps", 0)),
                    "unroll_batch": Earlier(128, (0,), ("unroll_steps", 0)),
                    "safety_weight": 0.0, "loss_power": 0.0, "on_policy_fraction": 0.0, "on_policy_steps": 10,
                    "unroll_weight": 1.0, "hypothesis_weight": 0.0, "saturation_weight": 0.0,
                    "saturation_limit": 1.0, "saturation_braking": True, "imitation_scenes": 0,
                    "imitation_weight": 1.0, "imitation_space": "controls", "imitation_clean": False,
                    "imitation_margin": 0.0, "imitation_batch": 64, "imitation_iterations": 200,
                    "imitation_reverse": False, "imitation_p_edge": -1.0, "imitation_p_close": -1.0,
                    "imitation_p_block": -1.0},
}


def from_dict(cls: type, data: dict, earlier: bool = True) -> Any:
    """Rebuild a (nested) config dataclass from :func:`to_dict` output; unknown keys are an error.

    ``earlier``: a removed option may hold a value older runs were trained with (an :class:`Earlier`
    entry of :data:`REMOVED`); False refuses it, for configs that are to be run again."""
    if not isinstance(data, dict):
        raise ConfigError(f"{cls.__name__}: expected a mapping, got {type(data).__name__}")
    kwargs = {}
    fields = {f.name: f for f in dataclasses.fields(cls)}
    removed = REMOVED.get(cls.__name__, {})
    for key, value in data.items():
        if key in removed and key not in fields:
            _check_removed(cls, data, key, removed[key], earlier)
            continue
        if key not in fields:
            raise ConfigError(f"{cls.__name__}: unknown key {key!r}")
        ftype = fields[key].type
        sub = _NESTED.get(ftype if isinstance(ftype, str) else getattr(ftype, "__name__", ""))
        if isinstance(value, list) and isinstance(fields[key].default, tuple):
            value = tuple(value)  # JSON has no tuples
        kwargs[key] = from_dict(sub, value, earlier) if sub else value
    return cls(**kwargs)


def _check_removed(cls: type, data: dict, key: str, entry: Any, earlier: bool) -> None:
    """``data[key]``, a stored value of the removed option ``key`` of ``cls``: passes where every run now
    behaves so (or where an :class:`Earlier` value is what older runs had: with ``earlier``, or where the
    option did nothing), else one ConfigError line saying which."""
    section, value = cls.__name__, data[key]
    now, before = (entry.now, entry.earlier) if isinstance(entry, Earlier) else (entry, ())
    if value == now:
        return
    if value in before:
        name, off = entry.idle
        held = data.get(name, next(f.default for f in dataclasses.fields(cls) if f.name == name))
        if earlier or held == off:
            return
        raise ConfigError(f"{section}: {key}={value!r} is an option that was removed: every run now has {now!r}, "
                          f"so a run trained with {value!r} ({name} {held!r}) cannot go on (docs/history.md, "
                          f"\"Options fixed as constants\")")
    also = (f"; configs of older runs may also hold {', '.join(map(repr, before))}, what they were trained with"
            if before else "")
    raise ConfigError(f"{section}: {key}={value!r} is an option that was removed (it now always behaves as "
                      f"{now!r}{also}; docs/history.md, \"Options removed\")")


def replace_path(cfg: Any, dotted: str, value: Any) -> Any:
    """Return ``cfg`` with the field at ``a.b.c`` replaced (frozen-safe)."""
    head, _, rest = dotted.partition(".")
    if not dataclasses.is_dataclass(cfg) or head not in {f.name for f in dataclasses.fields(cfg)}:
        raise ConfigError(f"unknown option {dotted!r}")
    if rest:
        return dataclasses.replace(cfg, **{head: replace_path(getattr(cfg, head), rest, value)})
    return dataclasses.replace(cfg, **{head: value})


def dumps(cfg: Any) -> str:
    return json.dumps(to_dict(cfg), indent=2, sort_keys=True)


_NESTED = {c.__name__: c for c in (VehicleConfig, SceneConfig, DynamicsConfig, CostConfig, ModelConfig,
                                   PlannerConfig, SyntheticConfig, TrainConfig, TrainRunConfig)}
