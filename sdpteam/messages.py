"""Message types of the sdpteam wire protocol and their strict msgpack codec.

Each message is a frozen dataclass with class attributes ``SCHEMA`` and ``VERSION``. On the
wire it is a msgpack map ``{"schema": SCHEMA, "v": VERSION, <field>: <value>, ...}``; tuples
travel as msgpack arrays (``[x, y]`` pairs, lists of maps for :class:`Sensed`).

Conventions: positions in metres in the world frame, angles in radians, linear velocities in
m/s, turn rates in rad/s, times in seconds since the world started. A planar team's positions
and velocities have two coordinates, a 3-D team's three (x, y, z; z up); a pose is the
position followed by the heading, (x, y, theta) or (x, y, z, theta). Within one message every
vector has the team's dimension. ``tick``, ``seq`` and
``epoch`` are non-negative counters.

Constructing a message checks and normalises its fields (lists become tuples, ints in float
fields become floats) and raises :class:`~sdpteam.errors.InvalidInput` on bad values.
:func:`decode` is strict and raises only :class:`~sdpteam.errors.ProtocolError`, whose
message names the schema and the field. This module does not import zenoh.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, ClassVar, Union

import msgpack

from sdpteam import limits
from sdpteam.errors import InvalidInput, ProtocolError
from sdpteam.protocol import DIAGNOSTIC_STATUSES, PROTOCOL_VERSION, STATUSES, TERM_WINDOW  # noqa: F401
from sdpteam.keys import validate_robot_id
from sdpteam.params import MAX_LATE_WINDOWS

__all__ = [
    "Sensed",
    "Observation",
    "Report",
    "Command",
    "Applied",
    "Diagnostics",
    "Control",
    "Message",
    "MESSAGE_TYPES",
    "APPLIED_REASONS",
    "CONTROL_ACTIONS",
    "PROTOCOL_VERSION",
    "TERM_WINDOW",
    "STATUSES",
    "DIAGNOSTIC_STATUSES",
    "encode",
    "decode",
    "validate_robot",
]

#: Values of :attr:`Applied.reason`.
APPLIED_REASONS: tuple[str, ...] = ("command", "watchdog", "limit", "late")
#: Values of :attr:`Control.action`.
CONTROL_ACTIONS: tuple[str, ...] = ("start", "stop", "tick")

# msgpack integers are 64-bit: anything outside cannot be encoded.
_INT_MIN = -(2**63)
_INT_MAX = 2**64 - 1
# Nesting limit of Diagnostics.record (keeps the recursive check far from Python's limit).
_RECORD_MAX_DEPTH = 32


class _FieldError(Exception):
    """Internal: a field failed its check; converted to InvalidInput or ProtocolError."""

    def __init__(self, path: str, reason: str) -> None:
        super().__init__(path, reason)
        self.path = path
        self.reason = reason


def _type_name(value: object) -> str:
    return type(value).__name__


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


# --------------------------------------------------------------------------- field checks


def _check_int(value: object, path: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _FieldError(path, f"expected int, got {_type_name(value)}")
    if not _INT_MIN <= value <= _INT_MAX:
        raise _FieldError(path, f"int {value} out of the 64-bit range")
    return value


def _check_float(value: object, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _FieldError(path, f"expected float, got {_type_name(value)}")
    if isinstance(value, int) and not _INT_MIN <= value <= _INT_MAX:
        raise _FieldError(path, f"number {value} out of range")
    result = float(value)
    if not math.isfinite(result):
        raise _FieldError(path, f"expected a finite float, got {result}")
    return result


def _check_record(value: object, path: str, depth: int = 0) -> Any:
    """A JSON-like value: None, bool, int, finite float, str, list or str-keyed dict.

    Returns a normalised deep copy (tuples become lists).
    """
    if depth > _RECORD_MAX_DEPTH:
        raise _FieldError(path, f"nested deeper than {_RECORD_MAX_DEPTH} levels")
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        return _check_int(value, path)
    if isinstance(value, float):
        return _check_float(value, path)
    if isinstance(value, (list, tuple)):
        return [_check_record(v, f"{path}[{i}]", depth + 1) for i, v in enumerate(value)]
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise _FieldError(path, f"expected str keys, got key {k!r}")
            out[k] = _check_record(v, _join(path, k), depth + 1)
        return out
    raise _FieldError(path, f"unsupported value type {_type_name(value)}")


_CHECKERS: dict[Any, Any] = {}


def _checker(hint: Any):
    """The check of one annotation, built once: a function (value, path, wire) that checks
    ``value`` against ``hint`` and returns it normalised. ``wire`` selects the source:
    decoded msgpack (nested dataclasses arrive as maps) or Python construction (nested
    dataclasses must be instances). (Dispatching on the annotation for every value cost
    more than the checks: a report of 20 sensed obstacles took about 1 ms to decode.)"""
    check = _CHECKERS.get(hint)
    if check is None:
        check = _CHECKERS[hint] = _make_checker(hint)
    return check


def _make_checker(hint: Any):
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        others = [a for a in args if a is not type(None)]
        if len(others) != 1:
            raise TypeError(f"unsupported annotation {hint!r}")  # a bug in this module
        inner = _checker(others[0])
        optional = len(others) < len(args)

        def check_union(value, path, wire):
            if value is None and optional:
                return None
            return inner(value, path, wire)
        return check_union
    if hint is str or hint is bool:
        def check_exact(value, path, wire, kind=hint):
            if not isinstance(value, kind):
                raise _FieldError(path, f"expected {kind.__name__}, got {_type_name(value)}")
            return value
        return check_exact
    if hint is int:
        return lambda value, path, wire: _check_int(value, path)
    if hint is float:
        return lambda value, path, wire: _check_float(value, path)
    if hint is dict or origin is dict:
        def check_map(value, path, wire):
            if not isinstance(value, dict):
                raise _FieldError(path, f"expected map, got {_type_name(value)}")
            return _check_record(value, path)
        return check_map
    if origin is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            inner = _checker(args[0])

            def check_seq(value, path, wire):
                if not isinstance(value, (list, tuple)):
                    raise _FieldError(path, f"expected array, got {_type_name(value)}")
                return tuple(inner(v, f"{path}[{i}]", wire) for i, v in enumerate(value))
            return check_seq
        parts = [_checker(a) for a in args]
        n = len(args)

        def check_tuple(value, path, wire):
            if not isinstance(value, (list, tuple)):
                raise _FieldError(path, f"expected array, got {_type_name(value)}")
            if len(value) != n:
                raise _FieldError(path, f"expected {n} elements, got {len(value)}")
            return tuple(c(v, f"{path}[{i}]", wire) for i, (c, v) in enumerate(zip(parts, value)))
        return check_tuple
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        def check_nested(value, path, wire):
            if isinstance(value, hint):
                return value
            if wire:
                if not isinstance(value, dict):
                    raise _FieldError(path, f"expected map, got {_type_name(value)}")
                return _build(hint, _fields_from_map(hint, value, path, wire=True))
            raise _FieldError(path, f"expected {hint.__name__}, got {_type_name(value)}")
        return check_nested
    raise TypeError(f"unsupported annotation {hint!r}")  # a bug in this module


def _build(cls: type, values: dict[str, Any]) -> Any:
    """An instance of the frozen dataclass ``cls`` from values :func:`_normalise` already
    checked (every field, and the class's rules): its ``__post_init__`` would only check
    them again."""
    obj = object.__new__(cls)
    for name, value in values.items():
        object.__setattr__(obj, name, value)
    return obj


_HINTS: dict[type, dict[str, Any]] = {}


def _field_hints(cls: type) -> dict[str, Any]:
    """The dataclass fields of ``cls`` and their resolved annotations, in order."""
    hints = _HINTS.get(cls)
    if hints is None:
        resolved = typing.get_type_hints(cls)
        hints = {f.name: resolved[f.name] for f in dataclasses.fields(cls)}
        _HINTS[cls] = hints
    return hints


_FIELD_CHECKS: dict[type, tuple] = {}


def _normalise(cls: type, values: dict[str, object], path: str, wire: bool) -> dict[str, Any]:
    """Check every field of ``cls`` in ``values`` (already complete) and run its rules."""
    checks = _FIELD_CHECKS.get(cls)
    if checks is None:
        checks = _FIELD_CHECKS[cls] = tuple((name, _checker(hint)) for name, hint in _field_hints(cls).items())
    out = {name: check(values[name], _join(path, name), wire) for name, check in checks}
    rules = getattr(cls, "_rules", None)
    if rules is not None:
        for name, reason in rules(out):
            raise _FieldError(_join(path, name), reason)
    return out


def _fields_from_map(cls: type, data: dict[Any, Any], path: str, wire: bool,
                     skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """Exact key check of a wire map against the fields of ``cls``, then :func:`_normalise`."""
    hints = _field_hints(cls)
    for key in data:
        if key in skip:
            continue
        if key not in hints:
            raise _FieldError(_join(path, str(key)), "unknown field")
    for name in hints:
        if name not in data:
            raise _FieldError(_join(path, name), "missing field")
    return _normalise(cls, {name: data[name] for name in hints}, path, wire)


def _post_init(self: Any) -> None:
    """Shared ``__post_init__``: normalise fields in place or raise InvalidInput."""
    cls = type(self)
    try:
        values = _normalise(cls, {n: getattr(self, n) for n in _field_hints(cls)}, "",
                            wire=False)
    except _FieldError as exc:
        label = getattr(cls, "SCHEMA", cls.__name__)
        raise InvalidInput(f"{label}: field '{exc.path}': {exc.reason}") from None
    for name, value in values.items():
        object.__setattr__(self, name, value)


def _rule_counters(values: dict[str, Any], *names: str) -> Iterable[tuple[str, str]]:
    for name in names:
        if values[name] < 0:
            yield name, f"must be >= 0, got {values[name]}"


def _rule_time(values: dict[str, Any]) -> Iterable[tuple[str, str]]:
    if values["t"] < 0.0:
        yield "t", f"time must be >= 0 s, got {values['t']}"
    why = limits.beyond(values["t"], "time")
    if why:
        yield "t", why


CONTINGENCIES: tuple[str, ...] = ("hold", "continue")  # Command.then


MAX_THEN_WINDOWS = MAX_LATE_WINDOWS  # the most windows a contingency may continue


def _rule_then(values: dict[str, Any]) -> Iterable[tuple[str, str]]:
    if values["then"] not in CONTINGENCIES:
        yield "then", f"expected one of {CONTINGENCIES}, got {str(values['then'])[:40]!r}"
        return
    w = values["then_windows"]
    if not 0 <= w <= MAX_THEN_WINDOWS:
        yield "then_windows", f"expected 0 to {MAX_THEN_WINDOWS} windows, got {w}"
    elif (w > 0) != (values["then"] == "continue"):
        yield "then_windows", (f"{w} window(s) with then={values['then']!r}: 'continue' takes 1 or "
                               "more, 'hold' takes 0")


DIMS = (2, 3)


def _rule_vector(values: dict[str, Any], name: str, dim: int | None = None) -> Iterable[tuple[str, str]]:
    """A position or velocity of 2 or 3 components (``dim``: exactly that many)."""
    k = len(values[name])
    if dim is None and k not in DIMS:
        yield name, f"expected 2 or 3 components (x, y[, z]), got {k}"
    elif dim is not None and k != dim:
        yield name, f"expected {dim} components as the rest of the message, got {k}"


def _rule_robot(values: dict[str, Any]) -> Iterable[tuple[str, str]]:
    try:
        validate_robot_id(values["robot"])
    except InvalidInput as exc:
        yield "robot", str(exc)


# --------------------------------------------------------------------------- message types


def _rule_bounds(values: dict[str, Any], **fields: str) -> Iterable[tuple[str, str]]:
    """Physical bounds (sdpteam.limits): field=kind for a number or an array of numbers."""
    for name, kind in fields.items():
        value = values[name]
        if value is None:
            continue
        items = value if isinstance(value, tuple) else (value,)
        for k, x in enumerate(items):
            why = limits.beyond(x, kind, allow_inf=False)
            if why:
                yield name + (f"[{k}]" if isinstance(value, tuple) else ""), why


def _rule_nonneg(values: dict[str, Any], *names: str) -> Iterable[tuple[str, str]]:
    for name in names:
        if values[name] is not None and values[name] < 0.0:
            yield name, f"must be >= 0, got {values[name]}"


def _rule_window(values: dict[str, Any]) -> Iterable[tuple[str, str]]:
    yield from _rule_bounds(values, window_start="time", window_end="time")
    if not values["window_end"] > values["window_start"]:
        yield "window_end", (f"the window must end after it starts, got "
                             f"[{values['window_start']}, {values['window_end']}]")
    if values["window_start"] < 0.0:
        yield "window_start", f"time must be >= 0 s, got {values['window_start']}"


@dataclass(frozen=True)
class Sensed:
    """One obstacle or target as a robot senses it (nested in messages, encoded as a map).

    Attributes:
        id: obstacle or target id (non-empty).
        position: (x, y) or (x, y, z) in metres, RELATIVE to the sensing robot, world axes.
        velocity: estimated (vx, vy[, vz]) in m/s, world axes.
        proximity: proximity radius p_j in metres (0.0 for targets).
        max_speed: its declared speed bound, m/s (at least the speed of ``velocity``).
        max_accel: its declared acceleration bound, m/s^2, or None for none.
    """

    id: str
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    proximity: float
    max_speed: float
    max_accel: float | None

    __post_init__ = _post_init

    @staticmethod
    def _rules(v: dict[str, Any]) -> Iterable[tuple[str, str]]:
        if not v["id"]:
            yield "id", "must be non-empty"
        yield from _rule_vector(v, "position")
        yield from _rule_vector(v, "velocity", len(v["position"]))
        yield from _rule_nonneg(v, "proximity", "max_speed", "max_accel")
        yield from _rule_bounds(v, position="coordinate", velocity="speed", proximity="distance",
                                max_speed="speed", max_accel="accel")
        speed = math.hypot(*v["velocity"])
        if speed > v["max_speed"] * (1 + 1e-9) + 1e-12:
            yield "velocity", (f"speed {speed:.6g} m/s exceeds the declared max_speed "
                               f"{v['max_speed']:.6g} m/s")


def _rule_pose_and_drive(v: dict[str, Any]) -> Iterable[tuple[str, str]]:
    pose = v["pose"]
    if len(pose) not in (3, 4):
        yield "pose", f"expected (x, y, theta) or (x, y, z, theta), got {len(pose)} components"
        return
    *xyz, theta = pose
    yield from _rule_bounds({"pose": tuple(xyz)}, pose="coordinate")
    why = limits.beyond(theta, "angle")
    if why:
        yield f"pose[{len(xyz)}]", why
    dim = len(xyz)
    yield from _rule_vector(v, "drive_velocity", dim)
    for kind in ("obstacles", "targets"):
        for k, s in enumerate(v[kind]):
            if len(s.position) != dim:
                yield f"{kind}[{k}].position", (f"{len(s.position)} components, the pose's position "
                                                f"has {dim}")
    if v["drive_epoch"] < -1:
        yield "drive_epoch", f"must be >= -1 (-1: holding), got {v['drive_epoch']}"
    yield from _rule_bounds(v, drive_velocity="speed", drive_turn_rate="turn_rate")


@dataclass(frozen=True)
class Observation:
    """World -> one agent, each tick: what the robot's sensors see, and what its drive is
    committed to.

    Attributes:
        robot: robot id.
        tick: world tick counter.
        t: world time in seconds of the tick.
        pose: true (x, y[, z], theta) of the robot, metres and radians, world frame.
        obstacles: obstacles within sensing range, positions relative to the robot.
        targets: targets within sensing range, positions relative to the robot.
        drive_epoch: the epoch of the command window the drive executes at ``t`` (it runs
            until the window of this tick's command starts), -1 when it is holding.
        drive_velocity: that window's (vx, vy[, vz]), m/s (zeros when holding; as many
            components as the pose's position).
        drive_turn_rate: that window's turn rate, rad/s.
    """

    SCHEMA: ClassVar[str] = "sdpteam/observation"
    VERSION: ClassVar[int] = PROTOCOL_VERSION

    robot: str
    tick: int
    t: float
    pose: tuple[float, ...]
    obstacles: tuple[Sensed, ...]
    targets: tuple[Sensed, ...]
    drive_epoch: int = -1
    drive_velocity: tuple[float, ...] = (0.0, 0.0)
    drive_turn_rate: float = 0.0

    __post_init__ = _post_init

    @staticmethod
    def _rules(v: dict[str, Any]) -> Iterable[tuple[str, str]]:
        yield from _rule_robot(v)
        yield from _rule_counters(v, "tick")
        yield from _rule_time(v)
        yield from _rule_pose_and_drive(v)


@dataclass(frozen=True)
class Report:
    """Agent -> coordinator: the robot's pose, what it senses and its drive's commitment.

    Attributes:
        robot: robot id.
        seq: the agent's report counter.
        tick: world tick of the observation this report is based on.
        t: world time in seconds of that observation.
        pose: (x, y[, z], theta), metres and radians, world frame.
        obstacles: sensed obstacles, positions relative to the robot (as sensed).
        targets: sensed targets, positions relative to the robot (as sensed).
        drive_epoch, drive_velocity, drive_turn_rate: as in the Observation.
        term: the highest coordinator term the agent has accepted a command of (0: none).
    """

    SCHEMA: ClassVar[str] = "sdpteam/report"
    VERSION: ClassVar[int] = PROTOCOL_VERSION

    robot: str
    seq: int
    tick: int
    t: float
    pose: tuple[float, ...]
    obstacles: tuple[Sensed, ...]
    targets: tuple[Sensed, ...]
    drive_epoch: int = -1
    drive_velocity: tuple[float, ...] = (0.0, 0.0)
    drive_turn_rate: float = 0.0
    term: int = 0

    __post_init__ = _post_init

    @staticmethod
    def _rules(v: dict[str, Any]) -> Iterable[tuple[str, str]]:
        yield from _rule_robot(v)
        yield from _rule_counters(v, "seq", "tick", "term")
        yield from _rule_time(v)
        yield from _rule_pose_and_drive(v)


@dataclass(frozen=True)
class Command:
    """Coordinator -> agent: the velocity to apply over one epoch's window.

    Attributes:
        robot: robot id.
        epoch: the epoch (the world tick whose observations it was computed from).
        seq: the coordinator's command counter for this robot.
        t: world time in seconds of that tick.
        velocity: (vx, vy[, vz]) in m/s, world frame.
        turn_rate: heading rate in rad/s.
        certified: whether the step passed the exact certificates (DESIGN.md §1.6).
        status: controller status, e.g. ``"optimal"`` or ``"fallback_hold"``.
        window_start, window_end: the world-time window (s) the command is valid for: t +
            latency allowance and that plus dt. An agent that receives it after
            window_start refuses it as late, and the robot's drive runs its contingency.
        then: the drive's contingency for the windows after this one, should the next
            commands not arrive in time: ``"hold"`` or ``"continue"`` (this command again,
            for up to ``then_windows`` windows until a command arrives in time, then hold;
            sent only where the coordinator certified it).
        then_windows: the windows of continuation (1 or more with ``"continue"``, 0 with
            ``"hold"``).
    """

    SCHEMA: ClassVar[str] = "sdpteam/command"
    VERSION: ClassVar[int] = PROTOCOL_VERSION

    robot: str
    epoch: int
    seq: int
    t: float
    velocity: tuple[float, ...]
    turn_rate: float
    certified: bool
    status: str
    window_start: float
    window_end: float
    term: int = 1
    then: str = "hold"
    then_windows: int = 0

    __post_init__ = _post_init

    @staticmethod
    def _rules(v: dict[str, Any]) -> Iterable[tuple[str, str]]:
        yield from _rule_robot(v)
        yield from _rule_counters(v, "epoch", "seq", "term")
        yield from _rule_then(v)
        yield from _rule_time(v)
        yield from _rule_vector(v, "velocity")
        yield from _rule_bounds(v, t="time", velocity="speed", turn_rate="turn_rate")
        yield from _rule_window(v)


@dataclass(frozen=True)
class Applied:
    """Agent -> world (the robot's drive): the command window the drive executes, and why.

    Attributes:
        robot: robot id.
        epoch: epoch of the command (of the last command for a watchdog stop).
        seq: seq of that command.
        velocity: (vx, vy[, vz]) in m/s, world frame, over the window.
        turn_rate: heading rate in rad/s over the window.
        reason: ``"command"`` (as commanded), ``"limit"`` (clipped to the robot's own
            limits), ``"late"`` (the command arrived after its window started: the robot
            holds, velocity 0) or ``"watchdog"`` (no fresh command for the watchdog period:
            the robot stops).
        window_start, window_end: the world-time window (s).
        latency: seconds from the command's observation (its ``t``) to its arrival at the
            agent, by the agent's estimate of world time.
        then, then_windows: the command's contingency (Command.then and then_windows), which
            the drive runs for the next windows if no command for them arrives in time
            (``"hold"`` and 0 for the other reasons).
    """

    SCHEMA: ClassVar[str] = "sdpteam/applied"
    VERSION: ClassVar[int] = PROTOCOL_VERSION

    robot: str
    epoch: int
    seq: int
    velocity: tuple[float, ...]
    turn_rate: float
    reason: str
    window_start: float
    window_end: float
    latency: float
    then: str = "hold"
    then_windows: int = 0

    __post_init__ = _post_init

    @staticmethod
    def _rules(v: dict[str, Any]) -> Iterable[tuple[str, str]]:
        yield from _rule_robot(v)
        yield from _rule_counters(v, "epoch", "seq")
        yield from _rule_then(v)
        if v["reason"] not in APPLIED_REASONS:
            yield "reason", f"expected one of {APPLIED_REASONS}, got {v['reason']!r}"
        yield from _rule_vector(v, "velocity")
        yield from _rule_bounds(v, velocity="speed", turn_rate="turn_rate", latency="time")
        yield from _rule_window(v)


@dataclass(frozen=True)
class Diagnostics:
    """Coordinator -> anyone, once per epoch: a JSON-like record of the solve.

    Attributes:
        epoch: the epoch (world tick) it belongs to; never reused for another.
        t: world time in seconds.
        record: str-keyed dict of None/bool/int/finite float/str/list/dict values
            (λ2 values, margins, objective terms, solve time in seconds, status ...).
            Stored as a normalised deep copy (tuples become lists).
        term: the term of the coordinator that solved it.
    """

    SCHEMA: ClassVar[str] = "sdpteam/diagnostics"
    VERSION: ClassVar[int] = PROTOCOL_VERSION

    epoch: int
    t: float
    record: dict[str, Any]
    term: int = 1

    __post_init__ = _post_init

    @staticmethod
    def _rules(v: dict[str, Any]) -> Iterable[tuple[str, str]]:
        yield from _rule_counters(v, "epoch", "term")
        yield from _rule_time(v)


@dataclass(frozen=True)
class Control:
    """World -> anyone: run announcements.

    Attributes:
        action: ``"start"``, ``"tick"`` or ``"stop"``.
        epoch: world tick / epoch counter the announcement refers to.
        t: world time in seconds.
    """

    SCHEMA: ClassVar[str] = "sdpteam/control"
    VERSION: ClassVar[int] = PROTOCOL_VERSION

    action: str
    epoch: int
    t: float

    __post_init__ = _post_init

    @staticmethod
    def _rules(v: dict[str, Any]) -> Iterable[tuple[str, str]]:
        if v["action"] not in CONTROL_ACTIONS:
            yield "action", f"expected one of {CONTROL_ACTIONS}, got {v['action']!r}"
        yield from _rule_counters(v, "epoch")
        yield from _rule_time(v)


Message = Union[Observation, Report, Command, Applied, Diagnostics, Control]

#: Top-level message types by schema.
MESSAGE_TYPES: dict[str, type] = {
    cls.SCHEMA: cls for cls in (Observation, Report, Command, Applied, Diagnostics, Control)
}

_HEADER = ("schema", "v")


# --------------------------------------------------------------------------- codec


def _to_wire(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _to_wire(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (tuple, list)):
        return [_to_wire(v) for v in value]
    if isinstance(value, dict):
        return {k: _to_wire(v) for k, v in value.items()}
    return value


def encode(msg: Message) -> bytes:
    """Encode a message as a msgpack map ``{"schema", "v", **fields}``.

    Raises:
        InvalidInput: if ``msg`` is not one of :data:`MESSAGE_TYPES`.
    """
    cls = type(msg)
    if MESSAGE_TYPES.get(getattr(cls, "SCHEMA", None)) is not cls:
        raise InvalidInput(f"cannot encode {cls.__name__}: not an sdpteam message type")
    wire: dict[str, Any] = {"schema": cls.SCHEMA, "v": cls.VERSION}
    wire.update(_to_wire(msg))
    return msgpack.packb(wire, use_bin_type=True)


def decode(data: bytes | bytearray | memoryview,
           expect: type | tuple[type, ...] | None = None) -> Message:
    """Decode one message, strictly.

    Args:
        data: msgpack bytes as produced by :func:`encode`.
        expect: a message type or tuple of types; any other schema is rejected.

    Raises:
        ProtocolError: for anything but a well-formed message of an expected type: not a
            map, unknown schema, unexpected schema, wrong version, missing or unknown field,
            wrong type (bool is not a number), NaN or inf, wrong array length, or a value
            outside its domain. The message names the schema and the field. No other
            exception type escapes.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"expected bytes, got {_type_name(data)}")
    try:
        # strict_map_key=False lets non-str keys through to the field checks, which name them.
        obj = msgpack.unpackb(data, raw=False, strict_map_key=False, use_list=True)
    except (ValueError, TypeError, msgpack.UnpackException, RecursionError) as exc:
        # UnicodeDecodeError, ExtraData, FormatError, StackError and OutOfData are
        # subclasses of ValueError / UnpackException.
        raise ProtocolError(f"malformed msgpack ({type(exc).__name__}: {exc})") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"message is not a map (got {_type_name(obj)})")
    schema = obj.get("schema")
    if not isinstance(schema, str):
        raise ProtocolError(f"field 'schema': missing or not a str (got {schema!r:.60})")
    cls = MESSAGE_TYPES.get(schema)
    if cls is None:
        raise ProtocolError(f"unknown schema {schema!r:.80}")
    if expect is not None:
        expected = expect if isinstance(expect, tuple) else (expect,)
        if cls not in expected:
            names = ", ".join(repr(getattr(e, "SCHEMA", e)) for e in expected)
            raise ProtocolError(f"{schema}: unexpected schema (expected {names})")
    version = obj.get("v")
    if isinstance(version, bool) or not isinstance(version, int):
        raise ProtocolError(f"{schema}: field 'v': missing or not an int (got {version!r:.60})")
    if version != cls.VERSION:
        raise ProtocolError(
            f"{schema}: field 'v': unsupported version {version} (expected {cls.VERSION})"
        )
    try:
        values = _fields_from_map(cls, obj, "", wire=True, skip=_HEADER)
    except _FieldError as exc:
        raise ProtocolError(f"{schema}: field '{exc.path}': {exc.reason}") from None
    return _build(cls, values)


def validate_robot(msg: Message, known_ids: Iterable[str]) -> Message:
    """Return ``msg`` if its ``robot`` field is one of ``known_ids``.

    Raises:
        ProtocolError: ``"unknown robot 'x'"`` (with the schema) otherwise.
        InvalidInput: if the message type has no ``robot`` field.
    """
    robot = getattr(msg, "robot", None)
    if robot is None:
        raise InvalidInput(f"{type(msg).__name__} has no robot field")
    if robot not in set(known_ids):
        raise ProtocolError(f"{type(msg).SCHEMA}: unknown robot {robot!r}")
    return msg
