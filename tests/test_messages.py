"""Round trips and strict decoding of sdpteam.messages (no transport)."""

from __future__ import annotations

import math
import random
import subprocess
import sys
from pathlib import Path
from typing import Any

import msgpack
import pytest

from sdpteam import messages as m
from sdpteam.errors import InvalidInput, ProtocolError

from .conftest import corrupt

OBSTACLE = m.Sensed(id="o1", position=(1.5, -2.0), velocity=(0.1, 0.0), proximity=0.4,
                    max_speed=0.5, max_accel=None)
TARGET = m.Sensed(id="t1", position=(3, 4), velocity=(0, 0), proximity=0, max_speed=0.4,
                  max_accel=1.5)

SAMPLES: dict[str, Any] = {
    "observation": m.Observation(robot="r1", tick=7, t=0.7, pose=(1.0, 2.0, math.pi / 2),
                                 obstacles=(OBSTACLE,), targets=(TARGET,), drive_epoch=6,
                                 drive_velocity=(0.5, -0.25), drive_turn_rate=0.01),
    "observation-empty": m.Observation(robot="r-2_b", tick=0, t=0.0, pose=(0, 0, 0),
                                       obstacles=(), targets=()),
    "report": m.Report(robot="r1", seq=3, tick=7, t=0.7, pose=(1.0, 2.0, -0.5),
                       obstacles=(OBSTACLE, OBSTACLE), targets=()),
    "command": m.Command(robot="r1", epoch=4, seq=4, t=0.8, velocity=(0.2, -0.1),
                         turn_rate=0.05, certified=True, status="optimal", window_start=0.85,
                         window_end=0.95, then="continue", then_windows=2),
    "applied": m.Applied(robot="r1", epoch=4, seq=4, velocity=(0.0, 0.0), turn_rate=0.0,
                         reason="late", window_start=0.85, window_end=0.95, latency=0.061),
    "diagnostics": m.Diagnostics(epoch=4, t=0.8, record={
        "lambda2": {"proximity": 14.2, "network": 0.31}, "solve_time": 0.012,
        "status": "optimal", "certified": True, "margins": [0.1, 0.2, (0.3, 4)],
        "note": None, "rounds": 3,
    }),
    "control": m.Control(action="tick", epoch=4, t=0.8),
    # a 3-D team's messages: positions and velocities of three components
    "observation-3d": m.Observation(robot="d1", tick=7, t=0.7, pose=(1.0, 2.0, 3.5, 0.0),
                                    obstacles=(m.Sensed(id="o1", position=(1.5, -2.0, -0.5),
                                                        velocity=(0.1, 0.0, 0.2), proximity=0.4,
                                                        max_speed=0.5, max_accel=None),),
                                    targets=(), drive_epoch=6, drive_velocity=(0.5, -0.25, 0.1)),
    "command-3d": m.Command(robot="d1", epoch=4, seq=4, t=0.8, velocity=(0.2, -0.1, 0.3),
                            turn_rate=0.0, certified=True, status="optimal", window_start=0.85,
                            window_end=0.95),
}


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_round_trip(name: str) -> None:
    msg = SAMPLES[name]
    data = m.encode(msg)
    assert isinstance(data, bytes)
    back = m.decode(data)
    assert back == msg
    assert type(back) is type(msg)
    assert m.decode(data, expect=type(msg)) == msg
    assert m.decode(data, expect=(m.Control, type(msg))) == msg


def test_every_message_type_has_a_sample() -> None:
    assert {type(s) for s in SAMPLES.values()} == set(m.MESSAGE_TYPES.values())
    for cls in m.MESSAGE_TYPES.values():
        assert cls.VERSION == m.PROTOCOL_VERSION == 5 and cls.SCHEMA.startswith("sdpteam/")


def test_wire_format_is_a_plain_map() -> None:
    wire = msgpack.unpackb(m.encode(SAMPLES["observation"]), raw=False)
    assert wire["schema"] == "sdpteam/observation" and wire["v"] == 5
    assert wire["pose"] == [1.0, 2.0, math.pi / 2]
    assert wire["obstacles"] == [
        {"id": "o1", "position": [1.5, -2.0], "velocity": [0.1, 0.0], "proximity": 0.4,
         "max_speed": 0.5, "max_accel": None}
    ]
    assert wire["drive_epoch"] == 6 and wire["drive_velocity"] == [0.5, -0.25]


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_every_other_version_is_refused(name) -> None:
    """Every version but the current one, older or newer, on every schema (a decoder that
    accepted an older protocol would pass a test of one wrong version only)."""
    wire = msgpack.unpackb(m.encode(SAMPLES[name]), raw=False)
    for v in [*range(m.PROTOCOL_VERSION), m.PROTOCOL_VERSION + 1, 2**32, -1, 2**63 - 1]:
        wire["v"] = v
        with pytest.raises(ProtocolError, match=f"field 'v'"):
            m.decode(msgpack.packb(wire))
    for v in (4.0, "4", None, [4], True):
        wire["v"] = v
        with pytest.raises(ProtocolError, match="field 'v'"):
            m.decode(msgpack.packb(wire))


def test_construction_normalises_and_validates() -> None:
    assert TARGET.position == (3.0, 4.0) and isinstance(TARGET.position[0], float)
    assert SAMPLES["diagnostics"].record["margins"][2] == [0.3, 4]
    with pytest.raises(InvalidInput, match="velocity"):
        m.Command(robot="r1", epoch=0, seq=0, t=0.0, velocity=(math.nan, 0.0),
                  turn_rate=0.0, certified=False, status="fallback", window_start=0.0,
                  window_end=0.1)
    window = {"window_start": 0.0, "window_end": 0.1, "latency": 0.0}
    with pytest.raises(InvalidInput, match="reason"):
        m.Applied(robot="r1", epoch=0, seq=0, velocity=(0, 0), turn_rate=0, reason="because", **window)
    with pytest.raises(InvalidInput, match="robot"):
        m.Applied(robot="r 1", epoch=0, seq=0, velocity=(0, 0), turn_rate=0, reason="limit", **window)
    with pytest.raises(InvalidInput):
        m.encode({"schema": "sdpteam/control"})  # type: ignore[arg-type]


def _wire(name: str) -> dict[str, Any]:
    return msgpack.unpackb(m.encode(SAMPLES[name]), raw=False)


def _set(d: dict[str, Any], path: tuple[Any, ...], value: Any) -> dict[str, Any]:
    target: Any = d
    for p in path[:-1]:
        target = target[p]
    target[path[-1]] = value
    return d


def _delete(d: dict[str, Any], path: tuple[Any, ...]) -> dict[str, Any]:
    target: Any = d
    for p in path[:-1]:
        target = target[p]
    del target[path[-1]]
    return d


# (case id, sample, mutation, text the error must contain)
MALFORMED = [
    ("unknown-schema", "control", lambda d: _set(d, ("schema",), "sdpteam/nope"), "sdpteam/nope"),
    ("schema-not-str", "control", lambda d: _set(d, ("schema",), 3), "schema"),
    ("no-schema", "control", lambda d: _delete(d, ("schema",)), "schema"),
    ("wrong-version", "command", lambda d: _set(d, ("v",), 6), "sdpteam/command: field 'v'"),
    ("previous-version", "command", lambda d: _set(d, ("v",), 4), "unsupported version 4"),
    ("old-version", "command", lambda d: _set(d, ("v",), 1), "unsupported version 1"),
    ("version-zero", "report", lambda d: _set(d, ("v",), 0), "unsupported version 0"),
    ("version-bool", "command", lambda d: _set(d, ("v",), True), "field 'v'"),
    ("no-version", "command", lambda d: _delete(d, ("v",)), "field 'v'"),
    ("missing-field", "command", lambda d: _delete(d, ("turn_rate",)),
     "sdpteam/command: field 'turn_rate': missing"),
    ("extra-field", "applied", lambda d: _set(d, ("colour",), "red"),
     "sdpteam/applied: field 'colour': unknown"),
    ("missing-nested", "observation", lambda d: _delete(d, ("obstacles", 0, "proximity")),
     "obstacles[0].proximity"),
    ("extra-nested", "report", lambda d: _set(d, ("obstacles", 1, "z"), 1.0), "obstacles[1].z"),
    ("str-for-float", "command", lambda d: _set(d, ("t",), "0.8"), "field 't'"),
    ("bool-for-float", "command", lambda d: _set(d, ("turn_rate",), False), "turn_rate"),
    ("bool-for-int", "report", lambda d: _set(d, ("seq",), True), "field 'seq'"),
    ("float-for-int", "report", lambda d: _set(d, ("tick",), 7.0), "field 'tick'"),
    ("int-for-bool", "command", lambda d: _set(d, ("certified",), 1), "certified"),
    ("int-for-str", "command", lambda d: _set(d, ("robot",), 1), "field 'robot'"),
    ("bytes-for-str", "command", lambda d: _set(d, ("status",), b"ok"), "status"),
    ("nan", "command", lambda d: _set(d, ("velocity", 0), math.nan), "velocity[0]"),
    ("inf", "observation", lambda d: _set(d, ("pose", 2), math.inf), "pose[2]"),
    ("nested-inf", "observation", lambda d: _set(d, ("targets", 0, "position", 1), -math.inf),
     "targets[0].position[1]"),
    ("record-nan", "diagnostics", lambda d: _set(d, ("record", "lambda2", "network"), math.nan),
     "record.lambda2.network"),
    ("record-int-key", "diagnostics", lambda d: _set(d, ("record",), {1: 2}), "record"),
    ("record-bytes", "diagnostics", lambda d: _set(d, ("record", "blob"), b"\x00"), "record.blob"),
    ("record-not-map", "diagnostics", lambda d: _set(d, ("record",), [1, 2]), "record"),
    ("pose-short", "report", lambda d: _set(d, ("pose",), [1.0, 2.0]), "pose"),
    ("pose-long", "report", lambda d: _set(d, ("pose",), [1.0, 2.0, 3.0, 4.0, 5.0]), "pose"),
    # a 3-D pose with a planar drive velocity and planar sensed obstacles: dimensions disagree
    ("pose-3d-drive-2d", "report", lambda d: _set(d, ("pose",), [1.0, 2.0, 3.0, 0.0]), "drive_velocity"),
    ("vec-long", "applied", lambda d: _set(d, ("velocity",), [0.0, 0.0, 0.0, 0.0]), "velocity"),
    ("vec-short", "command", lambda d: _set(d, ("velocity",), [0.5]), "velocity"),
    ("sensed-velocity-3d", "observation", lambda d: _set(d, ("obstacles", 0, "velocity"), [0.1, 0.0, 0.0]),
     "obstacles[0].velocity"),
    ("vec-not-array", "applied", lambda d: _set(d, ("velocity",), 0.0), "velocity"),
    ("sensed-not-map", "observation", lambda d: _set(d, ("obstacles", 0), [1, 2]), "obstacles[0]"),
    ("sensed-list-not-array", "observation", lambda d: _set(d, ("targets",), {}), "targets"),
    ("bad-reason", "applied", lambda d: _set(d, ("reason",), "whim"), "reason"),
    ("bad-action", "control", lambda d: _set(d, ("action",), "pause"), "action"),
    ("negative-seq", "command", lambda d: _set(d, ("seq",), -1), "seq"),
    ("negative-time", "control", lambda d: _set(d, ("t",), -0.1), "field 't'"),
    ("bad-robot-id", "command", lambda d: _set(d, ("robot",), "r/1"), "robot"),
    ("empty-robot-id", "command", lambda d: _set(d, ("robot",), ""), "robot"),
    ("negative-proximity", "report", lambda d: _set(d, ("obstacles", 0, "proximity"), -1.0),
     "proximity"),
    # finite but beyond physical bounds (sdpteam.limits): refused before any arithmetic
    ("absurd-speed", "report", lambda d: _set(d, ("obstacles", 0, "velocity", 0), 1e160),
     "obstacles[0].velocity[0]"),
    ("absurd-max-speed", "observation", lambda d: _set(d, ("obstacles", 0, "max_speed"), 1e160),
     "max_speed"),
    ("absurd-position", "report", lambda d: _set(d, ("pose", 0), 1e300), "pose[0]"),
    ("absurd-relative", "observation", lambda d: _set(d, ("targets", 0, "position", 0), -3e6),
     "targets[0].position[0]"),
    ("absurd-heading", "report", lambda d: _set(d, ("pose", 2), 1e9), "pose[2]"),
    ("absurd-command", "command", lambda d: _set(d, ("velocity", 1), 5e3), "velocity[1]"),
    ("absurd-applied", "applied", lambda d: _set(d, ("velocity", 0), 1e308), "velocity[0]"),
    ("absurd-turn", "applied", lambda d: _set(d, ("turn_rate",), -1e6), "turn_rate"),
    ("absurd-time", "control", lambda d: _set(d, ("t",), 1e12), "field 't'"),
    ("absurd-accel", "observation", lambda d: _set(d, ("targets", 0, "max_accel"), 1e9), "max_accel"),
    ("negative-accel", "observation", lambda d: _set(d, ("targets", 0, "max_accel"), -1.0), "max_accel"),
    ("faster-than-declared", "report", lambda d: _set(d, ("obstacles", 0, "velocity", 0), 0.9),
     "exceeds the declared max_speed"),
    ("drive-epoch", "report", lambda d: _set(d, ("drive_epoch",), -2), "drive_epoch"),
    ("absurd-drive", "observation", lambda d: _set(d, ("drive_velocity", 0), 2e3), "drive_velocity[0]"),
    ("window-reversed", "command", lambda d: _set(d, ("window_end",), 0.1), "window_end"),
    ("window-negative", "applied", lambda d: _set(_set(d, ("window_start",), -1.0), ("window_end",), 0.0),
     "window_start"),
    ("latency-absurd", "applied", lambda d: _set(d, ("latency",), 1e10), "latency"),
    ("bad-then", "command", lambda d: _set(d, ("then",), "sprint"), "field 'then': expected one of"),
    ("then-not-str", "applied", lambda d: _set(d, ("then",), 1), "then"),
    ("then-missing", "command", lambda d: {k: v for k, v in d.items() if k != "then"}, "then"),
]


@pytest.mark.parametrize("case, sample, mutate, needle", MALFORMED,
                         ids=[c[0] for c in MALFORMED])
def test_malformed_field_raises_protocol_error(case: str, sample: str, mutate: Any,
                                               needle: str) -> None:
    data = msgpack.packb(mutate(_wire(sample)), use_bin_type=True)
    with pytest.raises(ProtocolError) as info:
        m.decode(data)
    assert needle in str(info.value), str(info.value)
    if case not in {"unknown-schema", "schema-not-str", "no-schema"}:
        assert SAMPLES[sample].SCHEMA in str(info.value)


@pytest.mark.parametrize("payload", [
    msgpack.packb([1, 2, 3]),
    msgpack.packb("sdpteam/control"),
    msgpack.packb(None),
    msgpack.packb(1.5),
    b"",
    b"\xc1",  # never used
    b"\x81\xa6schema",  # truncated map
    m.encode(SAMPLES["control"]) + b"\x00",  # trailing data
    m.encode(SAMPLES["control"])[:-1],  # truncated
    b"\x81\x91\x01\x01",  # array as map key
    b"\xa2\xff\xfe",  # invalid utf-8 str
    msgpack.packb(msgpack.ExtType(5, b"xx")),
])
def test_not_a_message_raises_protocol_error(payload: bytes) -> None:
    with pytest.raises(ProtocolError):
        m.decode(payload)


def test_non_bytes_raises_protocol_error() -> None:
    with pytest.raises(ProtocolError):
        m.decode("not bytes")  # type: ignore[arg-type]


def test_unexpected_schema_raises_protocol_error() -> None:
    data = m.encode(SAMPLES["report"])
    with pytest.raises(ProtocolError, match="sdpteam/report.*sdpteam/command"):
        m.decode(data, expect=m.Command)
    with pytest.raises(ProtocolError, match="unexpected schema"):
        m.decode(data, expect=(m.Command, m.Applied))


def test_protocol_error_is_a_value_error() -> None:
    assert issubclass(ProtocolError, ValueError)


def test_fuzz_random_and_mutated_bytes_raise_only_protocol_error() -> None:
    rng = random.Random(20240611)
    valid = [m.encode(s) for s in SAMPLES.values()]
    for _ in range(3000):
        blob = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 64)))
        try:
            m.decode(blob)
        except ProtocolError:
            pass
    decoded_ok = 0
    for _ in range(5000):
        blob = corrupt(rng, rng.choice(valid))
        try:
            msg = m.decode(blob)
        except ProtocolError:
            continue
        decoded_ok += 1
        assert m.decode(m.encode(msg)) == msg  # whatever decodes is a valid message
    assert decoded_ok < 5000


def test_validate_robot() -> None:
    cmd = SAMPLES["command"]
    assert m.validate_robot(cmd, {"r1", "r2"}) is cmd
    with pytest.raises(ProtocolError, match="unknown robot 'r1'"):
        m.validate_robot(cmd, ["r2"])
    with pytest.raises(InvalidInput):
        m.validate_robot(SAMPLES["control"], ["r1"])


def test_codec_and_keys_do_not_import_zenoh() -> None:
    code = ("import sys, sdpteam.messages, sdpteam.keys; "
            "sys.exit('zenoh' in sys.modules or 'zenoh._ext' in sys.modules)")
    root = Path(__file__).resolve().parents[1]
    assert subprocess.run([sys.executable, "-c", code], cwd=root).returncode == 0


def test_a_message_mixing_dimensions_is_refused_naming_the_field() -> None:
    """A 3-D pose with a planar sensed obstacle (or the other way round) is refused by
    construction and on the wire, naming the obstacle."""
    flat = m.Sensed(id="o1", position=(1.5, -2.0), velocity=(0.1, 0.0), proximity=0.4,
                    max_speed=0.5, max_accel=None)
    with pytest.raises(InvalidInput, match=r"obstacles\[0\]\.position"):
        m.Report(robot="d1", seq=1, tick=1, t=0.1, pose=(0.0, 0.0, 1.0, 0.0), obstacles=(flat,),
                 targets=(), drive_velocity=(0.0, 0.0, 0.0))
    wire = msgpack.unpackb(m.encode(SAMPLES["observation-3d"]), raw=False)
    wire["obstacles"][0]["position"] = [1.5, -2.0]
    wire["obstacles"][0]["velocity"] = [0.1, 0.0]
    with pytest.raises(ProtocolError, match=r"obstacles\[0\]\.position"):
        m.decode(msgpack.packb(wire))
