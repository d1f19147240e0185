"""A run for Foxglove: recorded as MCAP, served live or replayed over Foxglove's WebSocket
protocol (foxglove-sdk), with a layout that shows it without any setup.

Everything comes from the run log (world.record): the MCAP file is derived from
``epochs.jsonl``, which stays the durable record, so a crash loses nothing the log has and
``sdpteam export DIR --mcap`` writes the file again at any time. Topics, each message
logged at the epoch's simulated time ``t``:

- ``/scene`` (``foxglove.SceneUpdate``, frame ``world``, z up): the robots (spheres), their
  proximity tolerances (flat discs), their sensor cones (triangle fans, where a robot has a
  field of view), the links in radio range (lines), the step each robot takes in the epoch
  (an arrow to its pose at the next epoch), the obstacles and their tolerances, the targets
  and the waypoint the coordinator steered for. A 3-D run (header ``dim`` 3) places every
  body at its height: the tolerances are translucent spheres (of the discs' radius), the
  links those within range in 3-D, the step arrows along the 3-D step.
- ``/certificates`` (JSON): ``k``, ``t``, ``status`` and its ``status_code`` (an index of
  STATUSES, for plots), ``certified``, ``lambda2`` (proximity, network, coverage),
  ``threshold`` and ``margin`` per certificate, ``solve_ms``, ``contacts``, and per robot
  its ``applied`` reason.

``layout(header)`` is a Foxglove layout (foxglove.layouts) with a 3D panel on ``/scene``,
plots of the Fiedler values against their thresholds, of the margins and of the solve
times, and the statuses over time; the run directory holds it as ``foxglove_layout.json``
(import it once in Foxglove: Layouts, Import from file).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import foxglove
from foxglove import layouts as fl
from foxglove.channels import SceneUpdateChannel
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CylinderPrimitive,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    TriangleListPrimitive,
    Vector3,
)

from sdpteam.errors import SdpteamError
from sdpteam.world.record import LAYOUT_FILE, MCAP_FILE, read_run

log = logging.getLogger(__name__)

SCENE_TOPIC = "/scene"
SERIES_TOPIC = "/certificates"
FRAME = "world"
#: status_code in /certificates is the index of the status here (-1: another)
STATUSES = ("optimal", "reduced_step", "deadline_step", "escape", "fallback_hold", "recovering",
            "uncertified_step", "uncertified_hold", "no_diagnostics")
CERTIFICATES = ("proximity", "network", "coverage", "clearance")

_ROBOT = Color(r=0.12, g=0.47, b=0.71, a=1.0)
_TOLERANCE = Color(r=0.12, g=0.47, b=0.71, a=0.18)
_CONE = Color(r=1.0, g=0.75, b=0.1, a=0.22)
_LINK = Color(r=0.3, g=0.65, b=0.3, a=0.7)
_STEP = Color(r=0.1, g=0.1, b=0.1, a=0.9)
_OBSTACLE = Color(r=0.84, g=0.15, b=0.16, a=1.0)
_OBSTACLE_TOL = Color(r=0.84, g=0.15, b=0.16, a=0.18)
_TARGET = Color(r=0.58, g=0.4, b=0.74, a=1.0)
_WAYPOINT = Color(r=0.0, g=0.0, b=0.0, a=0.8)
_FLAT = 0.02  # m: the height of a tolerance disc
_BODY = 0.12  # m: the radius a body is drawn with


def _ns(t: float) -> int:
    return int(round(float(t) * 1e9))


def _stamp(t: float) -> Timestamp:
    ns = _ns(t)
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _pose(x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=float(x), y=float(y), z=float(z)),
                orientation=Quaternion(z=math.sin(yaw / 2), w=math.cos(yaw / 2)))


def _toward(d: Sequence[float]) -> tuple[float, float, float, float]:
    """The unit quaternion (x, y, z, w) that turns the +x axis along ``d`` (3 components,
    not all 0): a yaw about z, then a pitch about the turned y axis (negative turns +x up)."""
    yaw = math.atan2(d[1], d[0])
    pitch = -math.atan2(d[2], math.hypot(d[0], d[1]))
    cy, sy, cp, sp = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(pitch / 2), math.sin(pitch / 2)
    return -sy * sp, cy * sp, sy * cp, cy * cp


def _disc(x: float, y: float, radius: float, color: Color) -> CylinderPrimitive:
    d = 2.0 * float(radius)
    return CylinderPrimitive(pose=_pose(x, y, -_FLAT / 2), size=Vector3(x=d, y=d, z=_FLAT),
                             bottom_scale=1.0, top_scale=1.0, color=color)


def _ball(x: float, y: float, color: Color, radius: float = _BODY,
          z: float | None = None) -> SpherePrimitive:
    """A sphere centred at height ``z``; without one (a planar run) resting on the ground."""
    d = 2.0 * radius
    return SpherePrimitive(pose=_pose(x, y, radius if z is None else z), size=Vector3(x=d, y=d, z=d),
                           color=color)


def _cone(x: float, y: float, heading: float, fov: Mapping[str, float],
          z: float = 0.01) -> TriangleListPrimitive:
    """The sensor cone as a fan of triangles (an unlimited range is drawn 10 m long)."""
    r = float(fov["range"]) if math.isfinite(float(fov["range"])) else 10.0
    a0, a1 = heading + float(fov["theta_min"]), heading + float(fov["theta_max"])
    steps = max(2, int(math.ceil((a1 - a0) / 0.1)))
    pts = []
    for i in range(steps):
        b0, b1 = a0 + (a1 - a0) * i / steps, a0 + (a1 - a0) * (i + 1) / steps
        pts += [Point3(x=x, y=y, z=z),
                Point3(x=x + r * math.cos(b0), y=y + r * math.sin(b0), z=z),
                Point3(x=x + r * math.cos(b1), y=y + r * math.sin(b1), z=z)]
    return TriangleListPrimitive(pose=_pose(0, 0), points=pts, color=_CONE)


def scene(header: Mapping[str, Any], epoch: Mapping[str, Any],
          after: Mapping[str, Any] | None = None) -> SceneUpdate:
    """The scene of one epoch (module docstring); ``after``: the next epoch's record, whose
    robot poses end the step arrows (none without it)."""
    stamp = _stamp(epoch["t"])
    dim = int(header.get("dim") or 2)
    flat = dim == 2  # a planar run's bodies rest on the ground, its tolerances are discs
    robots = header.get("robots") or []
    obstacles = header.get("obstacles") or []
    targets = header.get("targets") or []
    q = [list(map(float, p)) for p in epoch.get("robots") or []]
    nxt = [list(map(float, p)) for p in (after or {}).get("robots") or []]
    entities = []

    def entity(eid: str, **prims) -> None:
        entities.append(SceneEntity(timestamp=stamp, frame_id=FRAME, id=eid, **prims))

    def body(p: Sequence[float], color: Color, tolerance: float, tol_color: Color) -> dict[str, list]:
        """A body and its tolerance of radius ``tolerance``: a disc on the ground, or in 3-D
        a translucent sphere around it."""
        if flat:
            return {"spheres": [_ball(p[0], p[1], color)],
                    "cylinders": [_disc(p[0], p[1], tolerance, tol_color)]}
        return {"spheres": [_ball(p[0], p[1], color, z=p[2]),
                            _ball(p[0], p[1], tol_color, float(tolerance), z=p[2])]}

    links = []
    for i, (spec, p) in enumerate(zip(robots, q)):
        heading = p[dim] if len(p) > dim else 0.0
        z = 0.0 if flat else p[2]
        prims: dict[str, list] = {
            **body(p, _ROBOT, spec["proximity"], _TOLERANCE),
            "texts": [TextPrimitive(pose=_pose(p[0], p[1], z + 0.5), billboard=True, font_size=14.0,
                                    scale_invariant=True, color=_ROBOT, text=spec["id"])],
        }
        if spec.get("fov"):
            prims["triangles"] = [_cone(p[0], p[1], heading, spec["fov"], z + 0.01)]
        if spec.get("kinematics") == "unicycle":  # its heading, to the point the controller moves
            ahead = float(spec.get("axle_offset") or 0.0)
            prims["lines"] = [LinePrimitive(
                type=LinePrimitiveLineType.LineList, pose=_pose(0, 0), thickness=0.04, color=_ROBOT,
                points=[Point3(x=p[0], y=p[1], z=z + 0.1),
                        Point3(x=p[0] + ahead * math.cos(heading), y=p[1] + ahead * math.sin(heading),
                               z=z + 0.1)])]
        if i < len(nxt):
            step = [nxt[i][c] - p[c] for c in range(dim)]
            length = math.hypot(*step)
            if length > 1e-6:
                if flat:
                    pose = _pose(p[0], p[1], 0.05, math.atan2(step[1], step[0]))
                else:
                    ox, oy, oz, ow = _toward(step)
                    pose = Pose(position=Vector3(x=p[0], y=p[1], z=p[2]),
                                orientation=Quaternion(x=ox, y=oy, z=oz, w=ow))
                prims["arrows"] = [ArrowPrimitive(pose=pose,
                                                  shaft_length=0.7 * length, shaft_diameter=0.03,
                                                  head_length=0.3 * length, head_diameter=0.08,
                                                  color=_STEP)]
        entity(f"robot/{spec['id']}", **prims)
        for j in range(i + 1, min(len(robots), len(q))):
            reach = min(float(spec["comm_range"]), float(robots[j]["comm_range"]))
            if math.hypot(*(q[j][c] - p[c] for c in range(dim))) <= reach:
                links += [Point3(x=p[0], y=p[1], z=0.03 if flat else p[2]),
                          Point3(x=q[j][0], y=q[j][1], z=0.03 if flat else q[j][2])]
    entity("links", lines=[LinePrimitive(type=LinePrimitiveLineType.LineList, pose=_pose(0, 0),
                                         thickness=0.03, points=links, color=_LINK)])
    for spec, o in zip(obstacles, epoch.get("obstacles") or []):
        entity(f"obstacle/{spec['id']}", **body(o, _OBSTACLE, spec["proximity"], _OBSTACLE_TOL))
    for spec, g in zip(targets, epoch.get("targets") or []):
        entity(f"target/{spec['id']}", spheres=[_ball(g[0], g[1], _TARGET, 0.15, None if flat else g[2])])
    wp = epoch.get("waypoint")
    if wp is not None:
        entity("waypoint", spheres=[_ball(wp[0], wp[1], _WAYPOINT, 0.08, None if flat else wp[2])])
    return SceneUpdate(entities=entities)


def series(epoch: Mapping[str, Any]) -> dict:
    """The plottable record of one epoch (module docstring); null where a value is absent."""
    certs = epoch.get("certificates") or {}
    status = str(epoch.get("status"))
    lam = epoch.get("lambda2") or {}
    return {
        "k": epoch["k"], "t": epoch["t"], "status": status,
        "status_code": STATUSES.index(status) if status in STATUSES else -1,
        "certified": bool(epoch.get("certified")),
        "lambda2": {k: lam.get(k) for k in ("proximity", "network", "coverage")},
        "threshold": {k: (certs.get(k) or {}).get("threshold") for k in CERTIFICATES},
        "margin": {k: (certs.get(k) or {}).get("margin") for k in CERTIFICATES},
        "solve_ms": epoch.get("solve_ms"),
        "contacts": epoch.get("contacts", 0),
        "applied": list(epoch.get("applied") or []),
    }


_NUM = {"type": ["number", "null"]}
#: the JSON schema of /certificates (series())
SERIES_SCHEMA = {
    "title": "sdpteam.Certificates", "type": "object",
    "properties": {
        "k": {"type": "integer"}, "t": {"type": "number"}, "status": {"type": "string"},
        "status_code": {"type": "integer"}, "certified": {"type": "boolean"},
        "lambda2": {"type": "object", "properties": {k: _NUM for k in ("proximity", "network", "coverage")}},
        "threshold": {"type": "object", "properties": {k: _NUM for k in CERTIFICATES}},
        "margin": {"type": "object", "properties": {k: _NUM for k in CERTIFICATES}},
        "solve_ms": _NUM, "contacts": {"type": "integer"},
        "applied": {"type": "array", "items": {"type": "string"}},
    },
}


class Recorder:
    """The channels of one run in their own foxglove Context, so that a recording and a
    server of this run see only this run. Sinks: an MCAP file (``mcap``) and/or a WebSocket
    server (``port``; 0 picks a free one). Use as a context manager."""

    def __init__(self, header: Mapping[str, Any], *, mcap: str | Path | None = None,
                 port: int | None = None, host: str = "127.0.0.1",
                 playback: tuple[float, float] | None = None) -> None:
        self.header = header
        self.context = foxglove.Context()
        self._writer = foxglove.open_mcap(mcap, allow_overwrite=True, context=self.context) \
            if mcap is not None else None
        self.server = None
        if port is not None:
            try:
                self.server = foxglove.start_server(
                    name=f"sdpteam {header.get('scenario', '')}", host=host, port=port,
                    context=self.context,
                    playback_time_range=None if playback is None else (_ns(playback[0]), _ns(playback[1])))
            except Exception as exc:  # the port taken, a bad host: the SDK's own error
                self.close()
                raise SdpteamError(f"Foxglove live view: cannot listen on {host}:{port} ({exc})") from None
        self._scene = SceneUpdateChannel(SCENE_TOPIC, context=self.context)
        self._series = foxglove.Channel(SERIES_TOPIC, context=self.context, schema=SERIES_SCHEMA)
        if self._writer is not None:
            self._writer.write_metadata("sdpteam", {"scenario": str(header.get("scenario", "")),
                                                    "dt": str(header.get("dt", "")),
                                                    "layout": LAYOUT_FILE})

    @property
    def port(self) -> int | None:
        return None if self.server is None else self.server.port

    def log(self, epoch: Mapping[str, Any], after: Mapping[str, Any] | None = None) -> None:
        """Log one epoch (``after``: the next one, for the step arrows)."""
        t = _ns(epoch["t"])
        self._scene.log(scene(self.header, epoch, after), log_time=t)
        self._series.log(series(epoch), log_time=t)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self.server is not None:
            self.server.stop()
            self.server = None

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def layout(header: Mapping[str, Any]) -> fl.Layout:
    """The run's Foxglove layout: the scene in 3D (top-down for a planar run, looking
    obliquely down for a 3-D one; following nothing), and plots of lambda2 against its
    thresholds, of the margins, of the solve time, and of the status."""
    def plot(title: str, paths: Sequence[tuple[str, str]]) -> fl.PlotPanel:
        return fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=f"{SERIES_TOPIC}.{p}", label=label) for p, label in paths],
            show_legend=True, x_axis_val="timestamp"))

    three = fl.ThreeDeePanel(title="team", config=fl.ThreeDeeConfig(
        follow_mode="follow-none", follow_tf=FRAME, fixed_frame=FRAME,
        topics={SCENE_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        camera_state=fl.ThreeDeeCameraState(perspective=False, phi=0.0, distance=40.0)
        if int(header.get("dim") or 2) == 2 else
        fl.ThreeDeeCameraState(perspective=True, phi=60.0, theta_offset=45.0, distance=40.0)))
    lam = plot("Fiedler values and thresholds", [
        (f"lambda2.{k}", f"lambda2 {k}") for k in ("proximity", "network", "coverage")]
        + [(f"threshold.{k}", f"threshold {k}") for k in ("proximity", "network", "coverage")])
    margins = plot("margins", [(f"margin.{k}", k) for k in CERTIFICATES])
    solve = plot("solve time (ms)", [("solve_ms", "solve_ms")])
    status = plot("status (index of world.recording.STATUSES) and certified",
                  [("status_code", "status"), ("certified", "certified")])
    right = fl.SplitContainer(direction="column",
                              items=[fl.SplitItem(content=p) for p in (lam, margins, solve, status)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(content=three, proportion=3), fl.SplitItem(content=right, proportion=2)]))


def write_layout(dir: str | Path, header: Mapping[str, Any]) -> Path:
    """Write the run's layout as ``foxglove_layout.json`` into the run directory ``dir``
    (a live run writes it at its start, so that it can be imported while the run goes on)."""
    path = Path(dir) / LAYOUT_FILE
    path.write_text(layout(header).to_json())
    return path


def write_mcap(dir: str | Path) -> Path:
    """Write ``run.mcap`` and ``foxglove_layout.json`` into the run directory ``dir`` from
    its log (replacing earlier ones); returns the MCAP file's path."""
    d = Path(dir)
    header, epochs = read_run(d)
    path = d / MCAP_FILE
    with Recorder(header, mcap=path) as rec:
        for k, e in enumerate(epochs):
            rec.log(e, epochs[k + 1] if k + 1 < len(epochs) else None)
    write_layout(d, header)
    return path


def serve(dir: str | Path, *, port: int = 8765, host: str = "127.0.0.1", speed: float = 1.0,
          loop: bool = False, ready=None, stop=None) -> int:
    """Serve a recorded run over Foxglove's WebSocket protocol, at ``speed`` times its
    simulated time (0: as fast as possible), once or in a ``loop``, until done or ``stop``
    (a threading.Event) is set. ``ready(port)`` is called once the server listens.
    Returns the number of epochs sent."""
    d = Path(dir)
    header, epochs = read_run(d)
    if not epochs:
        return 0
    sent = 0
    span = (float(epochs[0]["t"]), float(epochs[-1]["t"]))
    with Recorder(header, port=port, host=host, playback=span) as rec:
        if ready is not None:
            ready(rec.port)
        while True:
            start = time.monotonic()
            for k, e in enumerate(epochs):
                if stop is not None and stop.is_set():
                    return sent
                if speed > 0:
                    wait = start + (float(e["t"]) - span[0]) / speed - time.monotonic()
                    if wait > 0:
                        (stop.wait(wait) if stop is not None else time.sleep(wait))
                rec.log(e, epochs[k + 1] if k + 1 < len(epochs) else None)
                sent += 1
            if not loop:
                return sent
