"""Scenario files (TOML): frozen, validated dataclasses loaded at the edge.

Unknown keys are rejected and every error names the file and the field. The format is
documented in docs/scenario-format.md; in short::

    [scenario]   name, dt (s), epochs, seed, goal_tolerance (m)
    [controller] any field of sdpteam.params.ControllerParams
    [world]      substeps, mode ("lockstep" | "realtime"), audit_margin (m)
    [agent]      watchdog (s)
    [liveness]   any field of sdpteam.params.LivenessParams (stall_time, route, relax, ...)
    [shape]      points = [[x, y], ...]     (one per robot, shape frame)
    [goal]       waypoint = [x, y] | follow = "target id" (and offset = [dx, dy]), weights = [...]

A team is planar or 3-D throughout: when its robots' positions have three coordinates
[x, y, z] (z up), every position, velocity, path point, shape point and waypoint has three
(docs/scenario-format.md, "3-D teams").
    [robot_defaults] any robot field, applied to every [[robots]] entry
    [[robots]]   id, position, heading, max_speed, max_turn_rate, proximity, comm_range,
                 sensing_radius, fov = {range, theta_min, theta_max[, phi_min, phi_max]}
    [[obstacles]] id, position, proximity, motion, velocity, path, speed, loop
    [[targets]]  id, position, motion, velocity, path, speed, loop
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import limits
from .errors import InvalidInput, ScenarioError
from .keys import ID_RE as _ID_RE
from .params import MAX_LATE_WINDOWS, ControllerParams, LivenessParams

MOTIONS = ("static", "constant", "waypoints", "adversarial")
KINEMATICS = ("holonomic", "unicycle")
#: [world] late_windows by default in real time: a loaded machine makes the whole team's
#: commands late in runs, and two in a row are common (docs/safety.md, "Late commands")
REALTIME_LATE_WINDOWS = 2
#: the latency allowance by default in real time, as a share of dt: from observation to the
#: window's start the reports travel, the coordinator solves and the commands travel back.
#: Measured on 2 cores at dt = 0.1 s (paper_formation, 10 robots and 13 processes): command
#: latency median 40-45 ms, p90 56-62 ms, and p90 76-94 ms in slow phases of the VM; with an
#: allowance of dt/2 a quarter to a half of the windows were late (docs/safety.md, "Late commands")
REALTIME_LATENCY_SHARE = 0.8
#: [controller] orientation_rate (rad/s) by default for a 3-D team: a formation that must
#: turn far turns as a body; at once (the paper's), robots of its layers crossed each other
#: to their new places and knotted (2 of 10 seeded flights stalled; none at 0.3-1.0 rad/s)
THREE_D_TURN_RATE = 0.5


def _pt(value: Any, where: str, kind: str = "coordinate", dim: int = 2) -> tuple[float, ...]:
    """[x, y] (dim 2) or [x, y, z] (dim 3) from the file, each within the physical bound of
    ``kind``."""
    want = "[x, y]" if dim == 2 else "[x, y, z]"
    if (not isinstance(value, (list, tuple))
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise ScenarioError(f"{where}: expected {want}, got {value!r}")
    if len(value) != dim:
        team = "a planar team's" if dim == 2 else "a 3-D team's"
        raise ScenarioError(f"{where}: expected {want} ({team} points have {dim} coordinates), "
                            f"got {value!r}")
    return tuple(_num(v, where, kind=kind) for v in value)


def _num(value: Any, where: str, *, positive: bool = False, nonneg: bool = False,
         allow_inf: bool = False, kind: str | None = None) -> float:
    """A number from the file; ``kind`` (a kind of sdpteam.limits) refuses values beyond
    their physical bound."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{where}: expected a number, got {value!r}")
    if isinstance(value, int) and abs(value) > 2**63:
        raise ScenarioError(f"{where}: {value} is out of range")
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ScenarioError(f"{where}: must be finite, got {value!r}")
    if positive and v <= 0:
        raise ScenarioError(f"{where}: must be > 0, got {value!r}")
    if nonneg and v < 0:
        raise ScenarioError(f"{where}: must be >= 0, got {value!r}")
    if kind is not None:
        why = limits.beyond(v, kind, allow_inf=allow_inf)
        if why:
            raise ScenarioError(f"{where}: {why}")
    return v


def _typed(table: dict, params: type, where: str) -> None:
    """Refuse a value of ``table`` whose TOML type does not fit its field of the dataclass
    ``params`` ("[controller].goal_gain: expected a number, got 'abc'"): numbers for float
    fields (an integer is a number; a string such as "2.0" is not), integers for int, true
    or false for bool, text for str, a list of numbers for a tuple of floats, a table for a
    dict; a field that takes text or an angle takes either. Infinite numbers only where the
    field's default is infinite."""
    fields = {f.name: f for f in dataclasses.fields(params)}
    for key, value in table.items():
        t, at = str(fields[key].type), f"{where}.{key}"
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        if t == "float":  # infinite only where that is the default (max_scale: no cap)
            _num(value, at, allow_inf=fields[key].default == math.inf)
        elif t == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise ScenarioError(f"{at}: expected an integer, got {value!r}")
        elif t == "bool":
            if not isinstance(value, bool):
                raise ScenarioError(f"{at}: expected true or false, got {value!r}")
        elif t == "str" or t.startswith("Objective"):
            if not isinstance(value, str):
                raise ScenarioError(f"{at}: expected text, got {value!r}")
        elif t == "str | float":
            if not (isinstance(value, str) or number):
                raise ScenarioError(f"{at}: expected text or a number, got {value!r}")
            if number:
                _num(value, at)
        elif t.startswith("tuple[float"):
            if not isinstance(value, list) or not value:
                raise ScenarioError(f"{at}: expected a non-empty list of numbers, got {value!r}")
            for k, v in enumerate(value):
                _num(v, f"{at}[{k}]")
        elif t == "dict":
            if not isinstance(value, dict):
                raise ScenarioError(f"{at}: expected a table, got {value!r}")
        else:  # a field added without a rule here: a bug, not the file's
            raise TypeError(f"{params.__name__}.{key}: no TOML type rule for {t!r}")


def _keys(table: dict, allowed: set[str], where: str, required: tuple[str, ...] = ()) -> None:
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: expected a table")
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ScenarioError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: "
                            f"{', '.join(sorted(allowed))}")
    for r in required:
        if r not in table:
            raise ScenarioError(f"{where}: missing required key {r!r}")


@dataclass(frozen=True)
class Fov:
    """A directional sensor: range (m), bearing (azimuth in 3-D) in [theta_min, theta_max]
    about the heading (rad); in a 3-D team also the elevation band [phi_min, phi_max] (rad
    above the horizontal; default every elevation)."""

    range: float
    theta_min: float
    theta_max: float
    phi_min: float = -math.pi / 2
    phi_max: float = math.pi / 2


@dataclass(frozen=True)
class RobotConfig:
    """A robot: initial pose, limits (m, m/s, rad/s) and sensors.

    kinematics: 'holonomic' (a point that moves in any direction at up to max_speed) or
    'unicycle' (differential drive: it drives forward or back along its heading at up to
    max_speed and turns at up to max_turn_rate; position is its axle's centre). A unicycle
    is controlled through the point ``axle_offset`` metres ahead of its axle
    (docs/robot-kinematics.md); ``body_radius`` (m, at most half the proximity tolerance,
    which then covers the body) is its footprint around the axle's centre.
    """

    id: str
    position: tuple[float, ...]  # (x, y) or, in a 3-D team, (x, y, z)
    heading: float = 0.0
    max_speed: float = 1.0
    max_turn_rate: float = math.inf
    proximity: float = 0.3
    comm_range: float = 5.0
    sensing_radius: float = 10.0
    fov: Fov | None = None
    kinematics: str = "holonomic"
    axle_offset: float = 0.0
    body_radius: float | None = None
    wheel_base: float | None = None  # m between a unicycle's wheels, with max_wheel_speed
    max_wheel_speed: float | None = None  # m/s of each wheel, forward or back

    @property
    def unicycle(self) -> bool:
        return self.kinematics == "unicycle"

    @property
    def point_speed(self) -> float:
        """The speed (m/s) the controlled point may move at in any direction: max_speed for a
        holonomic robot; for a unicycle, min(max_speed, axle_offset max_turn_rate), within
        which the point's velocity maps to a forward speed and a turn rate inside both limits."""
        if not self.unicycle:
            return self.max_speed
        top = min(self.max_speed, self.axle_offset * self.max_turn_rate)
        if self.wheel_base is not None:
            # |v| + |w| b / 2 <= the wheel speed: for u in any direction, |u| sqrt(1 + c^2)
            # with c = b / (2 l) (docs/robot-kinematics.md)
            c = self.wheel_base / (2 * self.axle_offset)
            top = min(top, self.max_wheel_speed / math.sqrt(1 + c * c))
        return top

    @property
    def turn_limit(self) -> float:
        """The fastest a unicycle can turn (rad/s): max_turn_rate, and with wheels
        2 max_wheel_speed / wheel_base (the wheels in opposite directions)."""
        if self.wheel_base is None:
            return self.max_turn_rate
        return min(self.max_turn_rate, 2 * self.max_wheel_speed / self.wheel_base)

    @property
    def speed_limit(self) -> float:
        """The fastest a robot's position can move (m/s): max_speed, and for a unicycle
        with wheels the wheel speed (both wheels forward)."""
        if self.wheel_base is None:
            return self.max_speed
        return min(self.max_speed, self.max_wheel_speed)

    @property
    def command_limits(self) -> tuple[float, float]:
        """The largest speed (m/s) and turn rate (rad/s) a command may give: a unicycle's
        command moves its controlled point (point_speed) and gives no turn rate (its heading
        follows from the motion)."""
        return (self.point_speed, 0.0) if self.unicycle else (self.max_speed, self.max_turn_rate)


@dataclass(frozen=True)
class MoverConfig:
    """An obstacle or a target and how the world moves it.

    motion: 'static'; 'constant' (``velocity`` m/s); 'waypoints' (along ``path`` at ``speed``
    m/s, looping if ``loop``); 'adversarial' (toward the nearest robot at ``speed``).
    proximity: p_j (m), obstacles only.
    max_speed (m/s), max_accel (m/s^2, inf: none): the declared bounds on how it moves,
    which the world enforces on every motion and the controller's certificates cover.
    Defaults: the motion's own speed, and 0 (static, constant) or inf (waypoints and
    adversarial turn at once). A motion faster than its max_speed is refused.
    """

    id: str
    position: tuple[float, ...]  # (x, y) or (x, y, z), as the team's
    motion: str = "static"
    velocity: tuple[float, ...] = (0.0, 0.0)
    path: tuple[tuple[float, ...], ...] = ()
    speed: float = 0.0
    loop: bool = False
    proximity: float = 0.0
    max_speed: float = 0.0
    max_accel: float = 0.0


@dataclass(frozen=True)
class GoalConfig:
    waypoint: tuple[float, ...] | None = None
    follow: str | None = None
    weights: tuple[float, ...] | None = None
    offset: tuple[float, ...] | None = None  # with follow: the waypoint is the target plus it (m)


@dataclass(frozen=True)
class WorldConfig:
    """substeps: integration steps per epoch; mode: lockstep or realtime; audit_margin: FCL
    spheres are the proximity tolerances shrunk by this much (m), so touching exactly at the
    tolerance does not count as contact. latency: the latency allowance (s), from an
    observation to the start of the window its command is executed in; None: 0 in lockstep,
    0.8 dt in real time (Scenario.latency). A command that reaches its agent later is refused
    and the robot holds for that window. late_windows: how many windows in a row a robot may
    hold (late commands, a lost agent) with the team still certified against obstacles; the
    controller keeps each step's end clear of every mover's reach over that many more
    windows. None: 2 in real time, 0 in lockstep (Scenario.late_windows). floor: a 3-D
    team's ground, its height z (m), or None for none: every robot's centre keeps half its
    proximity tolerance above it (certified like a pair's clearance, audited by the world)."""

    substeps: int = 5
    mode: str = "lockstep"
    audit_margin: float = 1e-6
    latency: float | None = None
    late_windows: int | None = None
    floor: float | None = None


@dataclass(frozen=True)
class AgentConfig:
    watchdog: float = 0.5  # seconds without a fresh command before the robot stops


@dataclass(frozen=True)
class Scenario:
    name: str
    dt: float
    epochs: int
    seed: int
    goal_tolerance: float
    robots: tuple[RobotConfig, ...]
    obstacles: tuple[MoverConfig, ...]
    targets: tuple[MoverConfig, ...]
    shape: tuple[tuple[float, ...], ...] | None
    goal: GoalConfig | None
    controller: dict
    world: WorldConfig = field(default_factory=WorldConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    source: str = "<string>"
    liveness: dict = field(default_factory=dict)  # sdpteam.params.LivenessParams fields

    # ------------------------------------------------------------------ derived
    @property
    def dim(self) -> int:
        """The team's dimension: 2 (planar) or 3 (positions (x, y, z), z up)."""
        return len(self.robots[0].position)

    @property
    def directional(self) -> bool:
        """True when robots carry headings (some robot has a directional sensor)."""
        return any(r.fov is not None for r in self.robots)

    @property
    def robot_ids(self) -> tuple[str, ...]:
        return tuple(r.id for r in self.robots)

    def robot(self, rid: str) -> RobotConfig:
        for r in self.robots:
            if r.id == rid:
                return r
        raise InvalidInput(f"unknown robot id {rid!r}; scenario {self.name} has "
                           f"{', '.join(self.robot_ids)}")

    def subset(self, robot_ids=None) -> list[int]:
        """The indices of the robots ``robot_ids`` in scenario order (None: all of them);
        InvalidInput naming any unknown id."""
        if robot_ids is None:
            return list(range(len(self.robots)))
        unknown = sorted(set(robot_ids) - set(self.robot_ids))
        if unknown:
            raise InvalidInput(f"unknown robot id(s) {', '.join(unknown)}; scenario {self.name} "
                               f"has {', '.join(self.robot_ids)}")
        return [k for k, rid in enumerate(self.robot_ids) if rid in set(robot_ids)]

    def liveness_params(self) -> LivenessParams:
        """The [liveness] parameters; a 3-D team has no route layer and no relaxation (both
        are planar: docs/liveness.md), so their defaults are off there."""
        if self.dim == 3:
            return LivenessParams(**{"route": False, "relax": "none", **self.liveness})
        return LivenessParams(**self.liveness)

    def controller_params(self) -> ControllerParams:
        """The [controller] parameters; a 3-D team's formation turns at THREE_D_TURN_RATE
        rad/s unless the file says otherwise (orientation_rate: it has no lanes to pass
        through itself, docs/three-d.md)."""
        if self.dim == 3:
            return ControllerParams(**{"orientation_rate": THREE_D_TURN_RATE, **self.controller})
        return ControllerParams(**self.controller)

    def follow_waypoint(self, targets) -> np.ndarray | None:
        """This epoch's waypoint when the goal follows a target: the target's predicted
        position at the end of the epoch's window (sensed position + (latency + dt) *
        velocity). None for a fixed waypoint, or when the target is not sensed (the
        controller then uses the goal it was built with)."""
        if self.goal is None or self.goal.follow is None or self.goal.follow not in targets.ids:
            return None
        k = targets.ids.index(self.goal.follow)
        return targets.positions[k] + (self.latency + self.dt) * targets.velocities[k] + self.follow_offset

    @property
    def follow_offset(self) -> np.ndarray:
        """Where the followed target's waypoint lies from the target ([goal] offset, m: an
        aerial team keeps above a ground target at its height); zeros by default."""
        off = None if self.goal is None else self.goal.offset
        return np.zeros(self.dim) if off is None else np.array(off, float)

    def obstacle_proximity(self) -> dict[str, float]:
        return {o.id: o.proximity for o in self.obstacles}

    def header(self) -> dict:
        """The run directory's header record (docs/run-directory.md)."""
        return {
            "scenario": self.name, "source": self.source, "dt": self.dt, "epochs": self.epochs,
            "seed": self.seed, "dim": self.dim,
            "robots": [
                {"id": r.id, "proximity": r.proximity, "comm_range": r.comm_range,
                 "max_speed": r.max_speed,
                 "max_turn_rate": None if math.isinf(r.max_turn_rate) else r.max_turn_rate,
                 "sensing_radius": r.sensing_radius,
                 "fov": None if r.fov is None else {
                     k: v for k, v in dataclasses.asdict(r.fov).items()
                     if self.dim == 3 or not k.startswith("phi_")},
                 "kinematics": r.kinematics, "axle_offset": r.axle_offset,
                 "wheel_base": r.wheel_base, "max_wheel_speed": r.max_wheel_speed,
                 "body_radius": r.body_radius if r.body_radius is not None else r.proximity / 2}
                for r in self.robots
            ],
            "obstacles": [{"id": o.id, "proximity": o.proximity, "motion": o.motion,
                           "max_speed": o.max_speed,
                           "max_accel": None if math.isinf(o.max_accel) else o.max_accel}
                          for o in self.obstacles],
            "targets": [{"id": t.id, "motion": t.motion, "max_speed": t.max_speed,
                         "max_accel": None if math.isinf(t.max_accel) else t.max_accel}
                        for t in self.targets],
            "mode": self.world.mode, "latency": self.latency, "late_windows": self.late_windows,
            "floor": self.world.floor,
            "shape": None if self.shape is None else [list(p) for p in self.shape],
            "goal": (list(self.goal.waypoint) if self.goal and self.goal.waypoint else None),
            "follow": self.goal.follow if self.goal else None,
            **({"follow_offset": list(self.goal.offset)} if self.goal and self.goal.offset else {}),
            "goal_tolerance": self.goal_tolerance,
            "liveness": dataclasses.asdict(self.liveness_params()),
            "controller": {k: (v if not isinstance(v, float) or math.isfinite(v) else None)
                           for k, v in self.controller.items() if k != "solver_options"},
        }

    @property
    def latency(self) -> float:
        """The latency allowance in seconds (WorldConfig.latency; default 0 in lockstep,
        REALTIME_LATENCY_SHARE dt in real time)."""
        if self.world.latency is not None:
            return self.world.latency
        return REALTIME_LATENCY_SHARE * self.dt if self.world.mode == "realtime" else 0.0

    @property
    def late_windows(self) -> int:
        """Windows in a row a robot may hold with the certificates still covering it
        (WorldConfig.late_windows; default REALTIME_LATE_WINDOWS in real time, where a
        command can be late, and 0 in lockstep, where the world waits for it)."""
        if self.world.late_windows is not None:
            return self.world.late_windows
        return REALTIME_LATE_WINDOWS if self.world.mode == "realtime" else 0

    def pincer_note(self) -> str | None:
        """What the certificates cannot promise against two or more obstacles that chase
        the robots ('adversarial'), or None. A robot at speed v gains distance on a chaser
        at speed V < v only moving within acos(V / v) of directly away from it, so two
        chasers closing in from more than 2 acos(V / v) apart leave it no direction that
        gains on both: a capture that a certificate of one epoch at a time does not see
        coming (docs/safety.md, "64 robots with chasers"). A chaser as fast as a robot can always
        reach it."""
        chasers = [o for o in self.obstacles if o.motion == "adversarial"]
        if not chasers or not self.robots:
            return None
        slowest = min(r.max_speed for r in self.robots)
        ratio = max(o.max_speed for o in chasers) / slowest if slowest > 0 else math.inf
        ids = ", ".join(o.id for o in chasers)
        if ratio >= 1.0:
            return (f"note: {ids} chase{'s' if len(chasers) == 1 else ''} at up to {ratio:.3g} x "
                    "the slowest robot's speed: contact may be unavoidable (the run then says so)")
        if len(chasers) < 2:
            return None
        half = math.degrees(math.acos(ratio))
        pincer = self.controller_params().pincer_time
        return (f"note: {ids} chase the robots at up to {ratio:.3g} x the slowest robot's speed; a "
                f"robot gains on a chaser only moving within {half:.0f} deg of directly away from "
                f"it, so two closing in on one robot from more than {2 * half:.0f} deg apart can "
                "capture it, which no per-epoch certificate prevents; "
                + (f"the controller puts such a robot's safety before the radio network once the "
                   f"chasers are within {pincer:g} s of it ([controller] pincer_time)" if pincer > 0 else
                   "[controller] pincer_time = 0: the radio network is kept until a chaser is "
                   "within threat_time"))



def _dimension(robots_raw: list) -> int:
    """The team's dimension from its robots' positions: 2 or 3 coordinates, the same for
    every robot (the first robot's count decides; a robot that differs is named)."""
    dims = []
    for k, r in enumerate(robots_raw):
        pos = r.get("position") if isinstance(r, dict) else None
        dims.append(len(pos) if isinstance(pos, (list, tuple)) and len(pos) in (2, 3) else None)
    first = next((d for d in dims if d is not None), 2)
    for k, d in enumerate(dims):
        if d is not None and d != first:
            rid = robots_raw[k].get("id", "?")
            raise ScenarioError(f"robots[{k}] ({rid}).position: {d} coordinates, the team's first "
                                f"robot has {first}: a team is planar or 3-D throughout")
    return first


def _check_id(value: Any, where: str) -> None:
    if not isinstance(value, str) or not _ID_RE.fullmatch(value):
        raise ScenarioError(f"{where}.id: {value!r} must be a non-empty string of letters, "
                            "digits, '_' or '-' (it becomes part of zenoh keys)")


_ROBOT_KEYS = {f.name for f in dataclasses.fields(RobotConfig)}
_MOVER_KEYS = {f.name for f in dataclasses.fields(MoverConfig)}


def _robot(table: dict, defaults: dict, where: str, dim: int = 2) -> RobotConfig:
    _keys(table, _ROBOT_KEYS, where)
    merged = {**defaults, **table}
    for r in ("id", "position"):
        if r not in merged:
            raise ScenarioError(f"{where}: missing required key {r!r}")
    _check_id(merged["id"], where)
    w = f"{where} ({merged['id']})"
    fov = None
    if merged.get("fov") is not None:
        f = merged["fov"]
        _keys(f, {"range", "theta_min", "theta_max", "phi_min", "phi_max"}, f"{w}.fov",
              ("range", "theta_min", "theta_max"))
        if dim == 2 and ("phi_min" in f or "phi_max" in f):
            raise ScenarioError(f"{w}.fov: phi_min and phi_max (the elevation band) are for a 3-D "
                                "team's sensors")
        fov = Fov(_num(f["range"], f"{w}.fov.range", positive=True, kind="distance"),
                  _num(f["theta_min"], f"{w}.fov.theta_min", kind="angle"),
                  _num(f["theta_max"], f"{w}.fov.theta_max", kind="angle"),
                  _num(f.get("phi_min", -math.pi / 2), f"{w}.fov.phi_min", kind="angle"),
                  _num(f.get("phi_max", math.pi / 2), f"{w}.fov.phi_max", kind="angle"))
        if not -math.pi <= fov.theta_min < fov.theta_max <= math.pi:
            raise ScenarioError(f"{w}.fov: need -pi <= theta_min < theta_max <= pi")
        # (an elevation within 1e-5 of straight up or down is that: -1.5708 for -pi/2)
        fov = dataclasses.replace(fov, **{k: math.copysign(math.pi / 2, v) for k, v in
                                          (("phi_min", fov.phi_min), ("phi_max", fov.phi_max))
                                          if abs(abs(v) - math.pi / 2) <= 1e-5})
        if not -math.pi / 2 <= fov.phi_min < fov.phi_max <= math.pi / 2:
            raise ScenarioError(f"{w}.fov: need -pi/2 <= phi_min < phi_max <= pi/2 (elevations)")
    r = RobotConfig(
        id=merged["id"],
        position=_pt(merged["position"], f"{w}.position", dim=dim),
        heading=_num(merged.get("heading", 0.0), f"{w}.heading", kind="angle"),
        max_speed=_num(merged.get("max_speed", 1.0), f"{w}.max_speed", nonneg=True, kind="speed"),
        max_turn_rate=_num(merged.get("max_turn_rate", math.inf), f"{w}.max_turn_rate",
                           nonneg=True, allow_inf=True, kind="turn_rate"),
        proximity=_num(merged.get("proximity", 0.3), f"{w}.proximity", positive=True, kind="distance"),
        comm_range=_num(merged.get("comm_range", 5.0), f"{w}.comm_range", positive=True, kind="distance"),
        sensing_radius=_num(merged.get("sensing_radius", 10.0), f"{w}.sensing_radius", positive=True,
                            kind="distance"),
        fov=fov,
        kinematics=merged.get("kinematics", "holonomic"),
        axle_offset=_num(merged.get("axle_offset", 0.0), f"{w}.axle_offset", nonneg=True, kind="distance"),
        body_radius=(None if merged.get("body_radius") is None else
                     _num(merged["body_radius"], f"{w}.body_radius", positive=True, kind="distance")),
        wheel_base=(None if merged.get("wheel_base") is None else
                    _num(merged["wheel_base"], f"{w}.wheel_base", positive=True, kind="distance")),
        max_wheel_speed=(None if merged.get("max_wheel_speed") is None else
                         _num(merged["max_wheel_speed"], f"{w}.max_wheel_speed", positive=True, kind="speed")),
    )
    if r.kinematics not in KINEMATICS:
        raise ScenarioError(f"{w}.kinematics: unknown {r.kinematics!r}; use {' or '.join(KINEMATICS)}")
    if r.unicycle:
        if not r.axle_offset > 0:
            raise ScenarioError(f"{w}.axle_offset: a unicycle needs axle_offset > 0 (m), the distance "
                                "ahead of its axle of the point it is controlled through")
        if (r.wheel_base is None) != (r.max_wheel_speed is None):
            raise ScenarioError(f"{w}: wheel_base and max_wheel_speed go together (the wheels' "
                                "spacing in m and their top speed in m/s)")
        if not math.isfinite(r.turn_limit):
            raise ScenarioError(f"{w}.max_turn_rate: a unicycle needs a finite turn-rate limit (rad/s), "
                                "or wheel_base and max_wheel_speed")
        if r.fov is not None:
            raise ScenarioError(f"{w}.fov: a directional sensor on a unicycle is not supported (its "
                                "heading follows its motion, so the controller cannot aim it)")
        if r.body_radius is not None and r.body_radius > r.proximity / 2 + 1e-12:
            raise ScenarioError(f"{w}.body_radius: {r.body_radius:g} m is more than half the proximity "
                                f"tolerance {r.proximity:g} m, which must cover the body (raise proximity "
                                f"to at least {2 * r.body_radius:g} m)")
    elif r.axle_offset or r.body_radius is not None or r.wheel_base is not None or r.max_wheel_speed is not None:
        raise ScenarioError(f"{w}: axle_offset, body_radius, wheel_base and max_wheel_speed are for "
                            "kinematics = \"unicycle\"")
    if r.proximity >= min(r.comm_range, r.sensing_radius):
        raise ScenarioError(f"{w}.proximity: {r.proximity} must be below comm_range and "
                            "sensing_radius (assumption A3)")
    if dim == 3 and r.unicycle:
        raise ScenarioError(f"{w}.kinematics: a unicycle drives on the ground; a 3-D team's robots "
                            "are holonomic (kinematics = \"holonomic\")")
    return r


def _mover(table: dict, where: str, obstacle: bool, dim: int = 2) -> MoverConfig:
    allowed = _MOVER_KEYS if obstacle else _MOVER_KEYS - {"proximity"}
    _keys(table, allowed, where, ("id", "position") + (("proximity",) if obstacle else ()))
    _check_id(table["id"], where)
    w = f"{where} ({table['id']})"
    motion = table.get("motion", "static")
    if motion not in MOTIONS:
        raise ScenarioError(f"{w}.motion: unknown {motion!r}; use one of {', '.join(MOTIONS)}")
    path = tuple(_pt(p, f"{w}.path[{k}]", dim=dim) for k, p in enumerate(table.get("path", [])))
    speed = _num(table.get("speed", 0.0), f"{w}.speed", nonneg=True, kind="speed")
    if motion == "waypoints" and (not path or speed <= 0):
        raise ScenarioError(f"{w}: motion 'waypoints' needs a non-empty path and speed > 0")
    if motion == "adversarial" and speed <= 0:
        raise ScenarioError(f"{w}: motion 'adversarial' needs speed > 0")
    loop = table.get("loop", False)
    if not isinstance(loop, bool):
        raise ScenarioError(f"{w}.loop: expected true or false")
    velocity = _pt(table.get("velocity", [0.0] * dim), f"{w}.velocity", kind="speed", dim=dim)
    # the motion's own speed, and the declared bounds (defaults: what the motion needs)
    own = {"static": 0.0, "constant": math.hypot(*velocity)}.get(motion, speed)
    max_speed = _num(table.get("max_speed", own), f"{w}.max_speed", nonneg=True, kind="speed")
    default_accel = 0.0 if motion in ("static", "constant") else math.inf
    max_accel = _num(table.get("max_accel", default_accel), f"{w}.max_accel", nonneg=True,
                     allow_inf=True, kind="accel")
    if own > max_speed * (1 + 1e-12):
        what = "velocity" if motion == "constant" else "speed"
        raise ScenarioError(
            f"{w}: its {motion} motion moves at {own:g} m/s ({what}), above its declared "
            f"max_speed {max_speed:g} m/s; raise max_speed to at least {own:g} or slow the motion")
    return MoverConfig(
        id=table["id"], position=_pt(table["position"], f"{w}.position", dim=dim), motion=motion,
        velocity=velocity, path=path, speed=speed, loop=loop,
        proximity=(_num(table["proximity"], f"{w}.proximity", positive=True, kind="distance")
                   if obstacle else 0.0),
        max_speed=max_speed, max_accel=max_accel,
    )


def loads(text: str, source: str = "<string>") -> Scenario:
    """Parse a scenario from TOML text; errors name ``source`` and the field."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    try:
        return _build(data, source)
    except ScenarioError as exc:
        msg = str(exc)
        raise ScenarioError(msg if msg.startswith(source) else f"{source}: {msg}") from None
    except InvalidInput as exc:
        raise ScenarioError(f"{source}: {exc}") from None


def load(path: str | Path) -> Scenario:
    """Load a scenario file. ``path`` may also name a bundled scenario ('paper_formation')."""
    p = resolve(path)
    return loads(p.read_text(), str(p))


def bundled_dir() -> Path:
    """The bundled scenarios: inside the package when installed from a wheel
    (sdpteam/scenarios), beside it in a source tree (scenarios/)."""
    here = Path(__file__).resolve().parent
    return here / "scenarios" if (here / "scenarios").is_dir() else here.parent / "scenarios"


def resolve(path: str | Path) -> Path:
    p = Path(path)
    if p.is_file():
        return p
    for cand in (bundled_dir() / p, bundled_dir() / f"{p}.toml"):
        if cand.is_file():
            return cand
    raise ScenarioError(f"{path}: no such scenario file (bundled: "
                        f"{', '.join(sorted(q.stem for q in bundled_dir().glob('*.toml')))})")


def _build(data: dict, source: str) -> Scenario:
    _keys(data, {"scenario", "controller", "world", "agent", "shape", "goal", "robot_defaults",
                 "robots", "obstacles", "targets", "liveness"}, "top level", ("scenario", "robots"))
    sc = data["scenario"]
    _keys(sc, {"name", "dt", "epochs", "seed", "goal_tolerance", "description"}, "[scenario]",
          ("name", "dt", "epochs"))
    dt = _num(sc["dt"], "[scenario].dt", positive=True, kind="time")
    epochs = sc["epochs"]
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise ScenarioError(f"[scenario].epochs: expected a positive integer, got {epochs!r}")
    seed = sc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ScenarioError("[scenario].seed: expected an integer")
    defaults = data.get("robot_defaults", {})
    _keys(defaults, _ROBOT_KEYS - {"id", "position"}, "[robot_defaults]")
    robots_raw = data["robots"]
    if not isinstance(robots_raw, list) or not robots_raw:
        raise ScenarioError("[[robots]]: need at least one robot")
    dim = _dimension(robots_raw)
    robots = tuple(_robot(r, defaults, f"robots[{k}]", dim) for k, r in enumerate(robots_raw))
    uni = [r.id for r in robots if r.unicycle]
    aimed = [r.id for r in robots if r.fov is not None]
    if uni and aimed:
        raise ScenarioError(f"[[robots]]: unicycles ({', '.join(uni[:4])}) and robots with directional "
                            f"sensors ({', '.join(aimed[:4])}) in one team are not supported: the "
                            "controller turns sensors, and a unicycle's heading follows its motion")
    obstacles = tuple(_mover(o, f"obstacles[{k}]", True, dim) for k, o in enumerate(data.get("obstacles", [])))
    targets = tuple(_mover(t, f"targets[{k}]", False, dim) for k, t in enumerate(data.get("targets", [])))
    ids = [r.id for r in robots] + [o.id for o in obstacles] + [t.id for t in targets]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise ScenarioError(f"ids must be unique across robots, obstacles and targets: {', '.join(dup)}")
    directional = any(r.fov is not None for r in robots)
    if targets and not directional:
        raise ScenarioError("[[targets]]: targets need robots with a fov")
    shape = None
    if "shape" in data:
        _keys(data["shape"], {"points"}, "[shape]", ("points",))
        pts = data["shape"]["points"]
        if not isinstance(pts, list) or len(pts) != len(robots):
            raise ScenarioError(f"[shape].points: need one point per robot ({len(robots)})")
        shape = tuple(_pt(p, f"[shape].points[{k}]", dim=dim) for k, p in enumerate(pts))
    goal = None
    if "goal" in data:
        g = data["goal"]
        _keys(g, {"waypoint", "follow", "weights", "offset"}, "[goal]")
        if "offset" in g and "follow" not in g:
            raise ScenarioError("[goal].offset: an offset is from a followed target (give follow)")
        if ("waypoint" in g) == ("follow" in g):
            raise ScenarioError("[goal]: give exactly one of waypoint or follow")
        if "follow" in g and g["follow"] not in {t.id for t in targets}:
            raise ScenarioError(f"[goal].follow: {g['follow']!r} is not a target id")
        weights = None
        if "weights" in g:
            w = g["weights"]
            if not isinstance(w, list) or len(w) != len(robots):
                raise ScenarioError(f"[goal].weights: need one weight per robot ({len(robots)})")
            weights = tuple(_num(v, f"[goal].weights[{k}]", nonneg=True) for k, v in enumerate(w))
        goal = GoalConfig(_pt(g["waypoint"], "[goal].waypoint", dim=dim) if "waypoint" in g else None,
                          g.get("follow"), weights,
                          _pt(g["offset"], "[goal].offset", dim=dim) if "offset" in g else None)
    ctrl = dict(data.get("controller", {}))
    allowed = {f.name for f in dataclasses.fields(ControllerParams)}
    _keys(ctrl, allowed, "[controller]")
    _typed(ctrl, ControllerParams, "[controller]")
    if "step_scales" in ctrl:
        ctrl["step_scales"] = tuple(ctrl["step_scales"])
    try:
        ControllerParams(**ctrl)
    except InvalidInput as exc:
        raise ScenarioError(f"[controller]: {exc}") from None
    live = dict(data.get("liveness", {}))
    _keys(live, {f.name for f in dataclasses.fields(LivenessParams)}, "[liveness]")
    _typed(live, LivenessParams, "[liveness]")
    try:
        LivenessParams(**live)
    except InvalidInput as exc:
        raise ScenarioError(f"[liveness]: {exc}") from None
    if dim == 3:
        if live.get("route") is True:
            raise ScenarioError("[liveness].route: the route layer plans in the plane; a 3-D team "
                                "has none (leave route out or set it false)")
        if live.get("relax", "none") != "none":
            raise ScenarioError(f"[liveness].relax: {live['relax']!r} (the column and lanes) is "
                                "planar; a 3-D team keeps its shape (relax = \"none\")")
    world = data.get("world", {})
    _keys(world, {"substeps", "mode", "audit_margin", "latency", "late_windows", "floor"}, "[world]")
    subs = world.get("substeps", 5)
    if isinstance(subs, bool) or not isinstance(subs, int) or subs < 1:
        raise ScenarioError("[world].substeps: expected a positive integer")
    mode = world.get("mode", "lockstep")
    if mode not in ("lockstep", "realtime"):
        raise ScenarioError(f"[world].mode: unknown {mode!r}; use lockstep or realtime")
    latency = world.get("latency")
    if latency is not None:
        latency = _num(latency, "[world].latency", nonneg=True, kind="time")
        if latency >= dt:
            raise ScenarioError(f"[world].latency: {latency:g} s must be below dt = {dt:g} s "
                                "(a command is executed within the epoch after its observation)")
    late = world.get("late_windows")
    if late is not None:
        if isinstance(late, bool) or not isinstance(late, int) or not 0 <= late <= MAX_LATE_WINDOWS:
            raise ScenarioError(f"[world].late_windows: expected an integer in [0, {MAX_LATE_WINDOWS}] "
                                f"(windows in a row a robot may hold), got {late!r}")
    floor = world.get("floor")
    if floor is not None:
        floor = _num(floor, "[world].floor", kind="coordinate")
        if dim != 3:
            raise ScenarioError("[world].floor: a floor is for a 3-D team (its robots' positions "
                                "[x, y, z]); a planar team moves on the ground")
        low = [r for r in robots if r.position[2] < floor + r.proximity / 2]
        if low:
            raise ScenarioError(f"[world].floor: robot {low[0].id} starts at z = {low[0].position[2]:g} m, "
                                f"below the floor {floor:g} m plus half its proximity "
                                f"({low[0].proximity / 2:g} m)")
        top = max(r.proximity for r in robots) / 2
        if goal is not None and goal.waypoint is not None and goal.waypoint[2] < floor + top:
            raise ScenarioError(f"[goal].waypoint: z = {goal.waypoint[2]:g} m is below the floor "
                                f"{floor:g} m plus half the largest proximity ({top:g} m): the team "
                                "could never arrive")
    wc = WorldConfig(subs, mode, _num(world.get("audit_margin", 1e-6), "[world].audit_margin",
                                      nonneg=True, kind="distance"), latency, late, floor)
    agent = data.get("agent", {})
    _keys(agent, {"watchdog"}, "[agent]")
    ac = AgentConfig(_num(agent.get("watchdog", 0.5), "[agent].watchdog", positive=True, kind="time"))
    return Scenario(
        name=str(sc["name"]), dt=dt, epochs=epochs, seed=seed,
        goal_tolerance=_num(sc.get("goal_tolerance", 0.5), "[scenario].goal_tolerance", positive=True),
        robots=robots, obstacles=obstacles, targets=targets, shape=shape, goal=goal,
        controller=ctrl, world=wc, agent=ac, source=source, liveness=live,
    )
