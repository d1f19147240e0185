"""Inputs of the controller core: robots, environment, goal and gains.

Conventions (as python-control writes them down):
- positions are metres in the world frame, arrays of shape (n, 2) for n robots of a planar
  team, (n, 3) for a team in space (x, y, z; z up); every array of one team has the same
  number of coordinates (``dim``);
- headings are radians, shape (n,), wrapped to (-pi, pi] (planar teams only);
- velocities are metres per second, shape (m, dim);
- ``dt`` is seconds; speeds m/s; turn rates rad/s.

All dataclasses are frozen; array fields are converted to read-only float arrays and
validated on construction, so a bad value is refused where it enters, with its name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from sdpteam import limits
from sdpteam.errors import InvalidInput
from sdpteam.params import ControllerParams, Objective  # noqa: F401  (re-exported)
from sdpteam.params import positive as _positive



def as_array(value, shape: tuple[int | None, ...], name: str, kind: str | None = None,
             allow_inf: bool = False) -> np.ndarray:
    """Return ``value`` as a read-only float64 array of ``shape`` (None: any), finite.

    kind: a physical kind of sdpteam.limits ('coordinate', 'speed', ...): entries beyond its
    bound are refused too. allow_inf: +inf is accepted (an absent bound).
    Raises InvalidInput naming ``name`` and the entry if the shape is wrong, an entry is NaN
    or inf, or beyond the physical bound.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name}: not numeric ({exc})") from None
    if arr.ndim == 1 and len(shape) == 2 and arr.size == 0:
        arr = arr.reshape(0, shape[1] if shape[1] is not None else 0)
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "x".join("*" if s is None else str(s) for s in shape)
        raise InvalidInput(f"{name}: expected shape {want}, got {'x'.join(map(str, arr.shape))}")
    bad = np.isnan(arr) | (np.isinf(arr) & ~(allow_inf & (arr > 0)))
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InvalidInput(f"{name}: entry {idx} is {arr[idx]} (must be finite)")
    if kind is not None:
        bound, unit = limits.BOUNDS[kind]
        over = np.isfinite(arr) & (np.abs(arr) > bound)
        if over.any():
            idx = tuple(int(i) for i in np.argwhere(over)[0])
            raise InvalidInput(f"{name}: entry {idx} is {arr[idx]:g}, beyond the physical "
                               f"bound of {bound:g} {unit}")
    arr.setflags(write=False)
    return arr


DIMS = (2, 3)


def as_points(value, rows: int | None, name: str, kind: str = "coordinate", dim: int | None = None) -> np.ndarray:
    """``value`` as a read-only array of ``rows`` points (None: any number) of 2 or 3
    coordinates (``dim``: exactly that many), checked as :func:`as_array` checks. An empty
    list is (0, dim or 2)."""
    arr = as_array(value, (rows, dim), name, kind)
    if arr.size == 0 and arr.shape[0] == 0 and arr.shape[1] not in DIMS:
        arr = np.zeros((0, 2 if dim is None else dim))
        arr.setflags(write=False)
    if arr.shape[1] not in DIMS:
        raise InvalidInput(f"{name}: points need 2 or 3 coordinates (x, y[, z]), got {arr.shape[1]}")
    return arr


@dataclass(frozen=True)
class FieldOfView:
    """A directional sensing cone (A7): range ``range`` (m), bearing in [theta_min, theta_max]
    (rad, relative to the robot's heading). In a 3-D team the heading is a yaw, the bearing
    the azimuth, the range the distance in space, and the sensor also sees only elevations
    (above the horizontal, rad) in [phi_min, phi_max]; the default [-pi/2, pi/2] is every
    elevation."""

    range: float
    theta_min: float
    theta_max: float
    phi_min: float = -math.pi / 2
    phi_max: float = math.pi / 2

    def __post_init__(self) -> None:
        _positive(self.range, "fov.range")
        # an elevation within 1e-5 of straight up or down is that (-1.5708 for -pi/2)
        for name in ("phi_min", "phi_max"):
            v = getattr(self, name)
            if isinstance(v, (int, float)) and abs(abs(v) - math.pi / 2) <= 1e-5:
                object.__setattr__(self, name, math.copysign(math.pi / 2, v))
        if not (-math.pi <= self.theta_min < self.theta_max <= math.pi):
            raise InvalidInput(
                f"fov: need -pi <= theta_min < theta_max <= pi, got "
                f"[{self.theta_min}, {self.theta_max}]"
            )
        if not (-math.pi / 2 <= self.phi_min < self.phi_max <= math.pi / 2):
            raise InvalidInput(
                f"fov: need -pi/2 <= phi_min < phi_max <= pi/2, got [{self.phi_min}, {self.phi_max}]")

    @property
    def elevation_limited(self) -> bool:
        return self.phi_min > -math.pi / 2 or self.phi_max < math.pi / 2


@dataclass(frozen=True)
class RobotSpec:
    """One robot's identity and limits.

    proximity: p_i (m), the distance no other body may come within.
    comm_range: b_i (m), the radio range.
    max_speed: v_i (m/s); max_turn_rate: omega_i (rad/s), used only with headings.
    fov: the directional sensor, or None.
    """

    id: str
    max_speed: float
    proximity: float
    comm_range: float
    max_turn_rate: float = math.inf
    fov: FieldOfView | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not self.id:
            raise InvalidInput(f"robot id must be a non-empty string, got {self.id!r}")
        _positive(self.max_speed, f"robot {self.id}: max_speed", allow_zero=True)
        _positive(self.proximity, f"robot {self.id}: proximity")
        _positive(self.comm_range, f"robot {self.id}: comm_range")
        if not self.max_turn_rate >= 0:
            raise InvalidInput(f"robot {self.id}: max_turn_rate must be >= 0")
        for name, kind in (("max_speed", "speed"), ("proximity", "distance"),
                           ("comm_range", "distance"), ("max_turn_rate", "turn_rate")):
            why = limits.beyond(getattr(self, name), kind, allow_inf=name == "max_turn_rate")
            if why:
                raise InvalidInput(f"robot {self.id}: {name} {why}")
        if self.proximity >= self.comm_range:
            raise InvalidInput(
                f"robot {self.id}: proximity {self.proximity} must be below comm_range "
                f"{self.comm_range} (assumption A3)"
            )


def _bounds(ids, velocities, max_speed, max_accel, what: str):
    """The declared motion bounds (m,), (m,) of obstacles or targets, checked against the
    velocity estimates: default speed bound |v| and acceleration bound 0 (the constant
    velocity model)."""
    m = len(ids)
    speed_now = np.sqrt((velocities * velocities).sum(axis=1))
    vmax = (speed_now.copy() if max_speed is None
            else np.array(as_array(max_speed, (m,), f"{what}.max_speed", "speed")))
    amax = (np.zeros(m) if max_accel is None
            else np.array(as_array(max_accel, (m,), f"{what}.max_accel", "accel", allow_inf=True)))
    for k, oid in enumerate(ids):
        if vmax[k] < 0 or amax[k] < 0:
            raise InvalidInput(f"{what} {oid}: motion bounds must be >= 0, got max_speed "
                               f"{vmax[k]} and max_accel {amax[k]}")
        if speed_now[k] > vmax[k] * (1 + 1e-9) + 1e-12:
            raise InvalidInput(f"{what} {oid}: velocity estimate {speed_now[k]:.6g} m/s exceeds "
                               f"its declared max_speed {vmax[k]:.6g} m/s")
    for a in (vmax, amax):
        a.setflags(write=False)
    return vmax, amax


@dataclass(frozen=True)
class Obstacles:
    """Sensed obstacles, observed at the epoch's observation time.

    ids; positions (m, dim) m; estimated velocities (m, dim) m/s; proximity tolerances p_j (m,) m.
    The declared motion bounds say where each obstacle can be later (DESIGN.md section 3):
    max_speed (m,) m/s (default: the speed of its velocity estimate) and max_accel (m,)
    m/s^2, +inf for none (default 0: constant velocity). radius (m,) m: how far from its
    reported position it may already be (default 0; a lost robot uses it). At a time t after
    the observation an obstacle lies in the disc of radius radius + max_speed t around its
    position and, with a finite max_accel, in the disc of radius radius + max_accel t^2 / 2
    around position + velocity t (see coordinator.reach).
    """

    ids: tuple[str, ...] = ()
    positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    velocities: np.ndarray | None = None
    proximity: np.ndarray | Sequence[float] = ()
    max_speed: np.ndarray | Sequence[float] | None = None
    max_accel: np.ndarray | Sequence[float] | None = None
    radius: np.ndarray | Sequence[float] | None = None

    def __post_init__(self) -> None:
        m = len(self.ids)
        object.__setattr__(self, "ids", tuple(self.ids))
        object.__setattr__(self, "positions", as_points(self.positions, m, "obstacles.positions"))
        D = self.positions.shape[1]
        vel = np.zeros((m, D)) if self.velocities is None else self.velocities
        object.__setattr__(self, "velocities", as_array(vel, (m, D), "obstacles.velocities", "speed"))
        prox = as_array(self.proximity, (m,), "obstacles.proximity", "distance")
        for oid, p in zip(self.ids, prox):
            if p <= 0:
                raise InvalidInput(f"obstacle {oid}: proximity must be > 0, got {p}")
        object.__setattr__(self, "proximity", prox)
        vmax, amax = _bounds(self.ids, self.velocities, self.max_speed, self.max_accel, "obstacles")
        object.__setattr__(self, "max_speed", vmax)
        object.__setattr__(self, "max_accel", amax)
        rad = as_array(np.zeros(m) if self.radius is None else self.radius, (m,),
                       "obstacles.radius", "distance")
        if (rad < 0).any():
            raise InvalidInput(f"obstacle {self.ids[int(np.argmin(rad))]}: radius must be >= 0")
        object.__setattr__(self, "radius", rad)

    def __len__(self) -> int:
        return len(self.ids)

    def predicted(self, dt: float) -> np.ndarray:
        """Positions after ``dt`` seconds at the estimated velocities, (m, dim)."""
        return self.positions + dt * self.velocities

    def joined(self, other: "Obstacles") -> "Obstacles":
        """These obstacles followed by ``other``'s (ids must not repeat)."""
        clash = set(self.ids) & set(other.ids)
        if clash:
            raise InvalidInput(f"obstacle id(s) {', '.join(sorted(clash))} appear twice")
        cat = np.concatenate
        return Obstacles(self.ids + other.ids, np.vstack([self.positions, other.positions]),
                         np.vstack([self.velocities, other.velocities]),
                         cat([self.proximity, other.proximity]), cat([self.max_speed, other.max_speed]),
                         cat([self.max_accel, other.max_accel]), cat([self.radius, other.radius]))


@dataclass(frozen=True)
class Targets:
    """Sensed targets to keep covered: ids, positions (u, dim), estimated velocities (u, dim),
    and declared motion bounds max_speed (u,) m/s, max_accel (u,) m/s^2 as for Obstacles."""

    ids: tuple[str, ...] = ()
    positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    velocities: np.ndarray | None = None
    max_speed: np.ndarray | Sequence[float] | None = None
    max_accel: np.ndarray | Sequence[float] | None = None

    def __post_init__(self) -> None:
        u = len(self.ids)
        object.__setattr__(self, "ids", tuple(self.ids))
        object.__setattr__(self, "positions", as_points(self.positions, u, "targets.positions"))
        D = self.positions.shape[1]
        vel = np.zeros((u, D)) if self.velocities is None else self.velocities
        object.__setattr__(self, "velocities", as_array(vel, (u, D), "targets.velocities", "speed"))
        vmax, amax = _bounds(self.ids, self.velocities, self.max_speed, self.max_accel, "targets")
        object.__setattr__(self, "max_speed", vmax)
        object.__setattr__(self, "max_accel", amax)

    def __len__(self) -> int:
        return len(self.ids)

    def predicted(self, dt: float) -> np.ndarray:
        return self.positions + dt * self.velocities


@dataclass(frozen=True)
class TeamState:
    """The team as observed: robot positions (n, dim) m and, where directional sensing is
    used, headings (n,) rad. velocities (n, dim) m/s and turn_rates (n,) rad/s: what each
    robot's drive is committed to from the observation until the epoch's window starts (the
    previous command still in flight; default: holding). The controller plans from the
    poses this motion reaches (see Controller, ``latency``)."""

    positions: np.ndarray
    headings: np.ndarray | None = None
    velocities: np.ndarray | None = None
    turn_rates: np.ndarray | None = None

    def __post_init__(self) -> None:
        pos = as_points(self.positions, None, "state.positions")
        object.__setattr__(self, "positions", pos)
        n, D = pos.shape
        if self.headings is not None:
            object.__setattr__(self, "headings", as_array(self.headings, (n,), "state.headings", "angle"))
        vel = np.zeros((n, D)) if self.velocities is None else self.velocities
        object.__setattr__(self, "velocities", as_array(vel, (n, D), "state.velocities", "speed"))
        turn = np.zeros(n) if self.turn_rates is None else self.turn_rates
        object.__setattr__(self, "turn_rates", as_array(turn, (n,), "state.turn_rates", "turn_rate"))

    @property
    def n(self) -> int:
        return self.positions.shape[0]

    @property
    def dim(self) -> int:
        return self.positions.shape[1]


@dataclass(frozen=True)
class Goal:
    """A waypoint for the virtual leader q_mu = w.q / (1.w) (eq. 20), in metres: (x, y) or
    (x, y, z) for a 3-D team.

    weights: w (n,), default uniform (the centroid).
    """

    waypoint: np.ndarray
    weights: np.ndarray | None = None

    def __post_init__(self) -> None:
        wp = as_array(self.waypoint, (None,), "goal.waypoint", "coordinate")
        if len(wp) not in DIMS:
            raise InvalidInput(f"goal.waypoint: expected (x, y) or (x, y, z), got {len(wp)} coordinates")
        object.__setattr__(self, "waypoint", wp)
        if self.weights is not None:
            w = as_array(self.weights, (None,), "goal.weights")
            if (w < 0).any() or w.sum() <= 0:
                raise InvalidInput("goal.weights must be >= 0 with a positive sum")
            object.__setattr__(self, "weights", w)
