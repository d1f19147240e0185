"""The run directory: a crash-tolerant JSON-lines log of ground truth, and its summary.

Format (a public contract)
--------------------------
``DIR/epochs.jsonl`` -- strict JSON (no NaN or Infinity; non-finite numbers are written as
null), one object per line:

- line 1: ``{"header": {...}}``. The header has at least ``dt`` (s); ``robots``, each with
  ``id``, ``proximity`` (m), ``comm_range`` (m), ``max_speed`` (m/s) and ``fov``
  (``{"range": m, "theta_min": rad, "theta_max": rad}`` relative to the heading, or null);
  ``obstacles``, each with ``id`` and ``proximity`` (m); ``targets``, each with ``id``;
  ``shape`` (list of [x, y] in m, one per robot, or null); ``goal`` ([x, y] m or null). It
  may hold a ``controller`` dict (e.g. ``network_epsilon``, ``coverage_epsilon``).
- every further line: one epoch, with at least ``k`` (epoch index), ``t`` (s), ground-truth
  ``robots`` ([x, y, theta] each, m and rad), ``obstacles`` ([x, y] each), ``targets``
  ([x, y] each), ``lambda2`` (``{"proximity", "network", "coverage"}``, each a float or null),
  ``status`` (str) and ``solve_ms`` (float or null), plus optional extras such as ``terms``
  (objective terms by name), ``certified`` (bool), ``contacts`` (int), ``min_separation``.

Each epoch line is flushed and fsynced when written, so a crash loses at most the line being
written; :func:`read_run` accepts such a truncated last line and reports it.

``DIR/summary.json`` -- written atomically at the end (see :func:`summarize` for its keys).
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections import Counter, deque
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from sdpteam.errors import InvalidInput

log = logging.getLogger(__name__)

EPOCHS_FILE = "epochs.jsonl"
#: the status the world records for an epoch whose diagnostics it never received
NO_PLAN = "no_diagnostics"
SUMMARY_FILE = "summary.json"
HEADER_KEYS = ("dt", "robots", "obstacles", "targets", "shape", "goal")
EPOCH_KEYS = ("k", "t", "robots", "obstacles", "targets", "lambda2", "status", "solve_ms")

#: why an epoch with a plan was not executed as certified (the epoch's ``uncertified``, the
#: summary's counts): ``safety`` a collision certificate failed (or none was named: nothing
#: said the step was safe); ``connectivity`` only the network certificates failed;
#: ``coverage`` only the coverage certificate; ``connectivity+coverage`` only those two;
#: ``execution`` the step was certified but not executed as such (a late command, or a
#: hold or contingency no certificate covered). An epoch whose first part runs the
#: window before it (the latency allowance) takes the worse of its own cause and that
#: window's (merged_cause).
UNCERTIFIED_CAUSES = ("safety", "connectivity", "coverage", "connectivity+coverage", "execution")
COVERAGE_CERTIFICATES = frozenset({"coverage"})
CONNECTIVITY_CERTIFICATES = frozenset({"network", "range_links"})


def failed_kind(certificates: Any) -> str:
    """The cause (UNCERTIFIED_CAUSES) of a step the coordinator did not certify, from its
    record's ``certificates`` (name -> {..., ``passed``}): what the failed ones certify."""
    failed = {str(k) for k, c in certificates.items()
              if isinstance(c, Mapping) and c.get("passed") is False} if isinstance(certificates, Mapping) else set()
    other = failed - COVERAGE_CERTIFICATES - CONNECTIVITY_CERTIFICATES
    if other or not failed:
        return "safety"
    kinds = [name for name, group in (("connectivity", CONNECTIVITY_CERTIFICATES),
                                      ("coverage", COVERAGE_CERTIFICATES)) if failed & group]
    return "+".join(kinds)


def merged_cause(*causes: str | None) -> str | None:
    """The cause of an epoch whose parts failed for ``causes`` (None: that part was
    certified): safety before execution before the certificates that failed, joined."""
    got = {c for c in causes if c}
    if not got:
        return None
    for worst in ("safety", "execution"):
        if worst in got:
            return worst
    kinds = {k for c in got for k in c.split("+")}
    return "+".join(k for k in ("connectivity", "coverage") if k in kinds)


def to_json_value(value: Any) -> Any:
    """A strict-JSON copy of ``value``: non-finite floats become None, numpy scalars and
    arrays become Python numbers and lists, tuples become lists, mapping keys strings."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.ndarray):
        return to_json_value(value.tolist())
    if isinstance(value, Mapping):
        return {str(k): to_json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_json_value(v) for v in value]
    raise InvalidInput(f"cannot record a value of type {type(value).__name__}: {value!r}")


def _dumps(value: Any) -> str:
    return json.dumps(to_json_value(value), allow_nan=False, separators=(",", ":"))


def _missing(record: Mapping, keys: Sequence[str], what: str) -> None:
    missing = [k for k in keys if k not in record]
    if missing:
        raise InvalidInput(f"{what} lacks required keys {missing}")


#: what a run writes into its directory, and all that --overwrite removes: the epoch log,
#: the summary, the progress counter, the figures (world.figures), the Foxglove recording
#: and layout (world.recording) and the processes' logs
PROGRESS_FILE = "progress.json"
TRAJECTORIES_FILE = "trajectories.png"
TIMESERIES_FILE = "timeseries.png"
MCAP_FILE = "run.mcap"  # world.recording
LAYOUT_FILE = "foxglove_layout.json"
GIF_FILE = "run.gif"  # world.animate
BAG_DIR = "rosbag2"  # world.rosbag
RUN_FILES = (EPOCHS_FILE, SUMMARY_FILE, PROGRESS_FILE, TRAJECTORIES_FILE, TIMESERIES_FILE,
             MCAP_FILE, LAYOUT_FILE, GIF_FILE)
RUN_DIRS = ("logs", BAG_DIR)


def prepare_run_dir(path: str | Path, overwrite: bool = False) -> Path:
    """Make ``path`` ready for a new run and return it: created (with its parents) if absent.
    A directory that already holds a run (its epoch log or summary) is refused unless
    ``overwrite``, which removes that run's files (RUN_FILES, RUN_DIRS) and nothing else.
    A path that is not a directory is refused."""
    import shutil
    d = Path(path)
    if d.exists() and not d.is_dir():
        raise InvalidInput(f"{d}: exists and is not a directory; choose another --out")
    held = [name for name in (EPOCHS_FILE, SUMMARY_FILE) if (d / name).exists()]
    if held and not overwrite:
        raise InvalidInput(f"{d}: already holds a run ({', '.join(held)}); pass --overwrite to "
                           "replace it, or choose another --out")
    if held or overwrite:
        for name in RUN_FILES:
            f = d / name
            if f.is_file() or f.is_symlink():
                f.unlink()
        for name in RUN_DIRS:
            if (d / name).is_dir() and not (d / name).is_symlink():
                shutil.rmtree(d / name)
    d.mkdir(parents=True, exist_ok=True)
    return d


def hand_over(dir: str | Path, uid: int, gid: int) -> None:
    """Make the run directory ``dir`` and everything below it owned by ``uid``:``gid`` (a
    world in a container writes as root). A failure is logged, not raised: the run is
    already recorded."""
    d = Path(dir)
    try:
        for p in [d, *d.rglob("*")]:
            os.chown(p, uid, gid, follow_symlinks=False)
    except OSError as exc:
        log.warning("world: could not hand %s over to %d:%d (%s)", d, uid, gid, exc)


def write_progress(dir: str | Path, done: int, total: int, t: float, wall_s: float) -> None:
    """The world's counter, for progress displays: ``progress.json`` with the epochs done,
    of how many, the simulated time (s) and the wall time since the run started (s).
    Written atomically (no fsync: it is a display aid, the log is the record)."""
    p = Path(dir) / PROGRESS_FILE
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps({"done": done, "total": total, "t": t, "wall_s": wall_s}))
    os.replace(tmp, p)


def read_progress(dir: str | Path) -> dict | None:
    """``progress.json`` of a run directory, or None while there is none (or it is unreadable)."""
    try:
        d = json.loads((Path(dir) / PROGRESS_FILE).read_text())
        return d if isinstance(d, dict) and isinstance(d.get("done"), int) else None
    except (OSError, ValueError):
        return None


def write_json_atomic(path: str | Path, value: Any) -> None:
    """Write ``value`` as strict, indented JSON to ``path`` via a temporary file and
    ``os.replace``, so readers see the old file or the whole new one."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(json.dumps(to_json_value(value), allow_nan=False, indent=2) + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class RunWriter:
    """Writer of one run directory (module docstring: format).

    dir: the run directory, created with its parents. header: the header dict (required
    keys: ``HEADER_KEYS``); it is written at once. An existing ``epochs.jsonl`` is an error
    unless ``overwrite``. Use as a context manager; leaving the block without :meth:`close`
    closes the log without a summary.
    """

    def __init__(self, dir: str | Path, header: Mapping[str, Any], *,
                 overwrite: bool = False) -> None:
        _missing(header, HEADER_KEYS, "run header")
        self.dir = Path(dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.path = self.dir / EPOCHS_FILE
        if self.path.exists() and not overwrite:
            raise InvalidInput(f"{self.path} exists; pass overwrite=True to replace it")
        self._file = open(self.path, "w", encoding="utf-8")
        self.n_epochs = 0
        self._write_line({"header": header})

    def _write_line(self, record: Mapping[str, Any]) -> None:
        if self._file.closed:
            raise InvalidInput(f"{self.path} is closed")
        self._file.write(_dumps(record) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def write_epoch(self, record: Mapping[str, Any]) -> None:
        """Append one epoch (required keys: ``EPOCH_KEYS``); durable when this returns."""
        _missing(record, EPOCH_KEYS, f"epoch record {self.n_epochs}")
        self._write_line(record)
        self.n_epochs += 1

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        """Close the epoch log and, if given, write ``summary.json`` atomically."""
        if not self._file.closed:
            self._file.close()
        if summary is not None:
            write_json_atomic(self.dir / SUMMARY_FILE, summary)

    @property
    def closed(self) -> bool:
        return self._file.closed

    def __enter__(self) -> RunWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if not self._file.closed:
            if exc_type is None:
                log.info("run %s closed without a summary", self.dir)
            self._file.close()


class Epochs(list):
    """The epochs of a run (a list of dicts); ``truncated`` is True when the last line of
    the log was cut short (a crash while writing) and was dropped."""

    truncated: bool = False


def read_run(dir: str | Path) -> tuple[dict, Epochs]:
    """Read ``DIR/epochs.jsonl``: returns (header, epochs).

    A last line that is not complete JSON (a crash mid-write) is dropped with a warning and
    ``epochs.truncated`` set; any other malformed line raises :class:`InvalidInput` naming
    the file and line.
    """
    path = Path(dir) / EPOCHS_FILE
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as e:
        raise InvalidInput(f"{path}: no such run log") from e
    lines = text.split("\n")
    complete = text.endswith("\n")
    if complete:
        lines.pop()  # the empty string after the final newline
    epochs = Epochs()
    header: dict | None = None
    for n, line in enumerate(lines, start=1):
        last = n == len(lines)
        try:
            record = json.loads(line)
        except json.JSONDecodeError as e:
            if last and not complete:
                log.warning("%s: dropped truncated last line %d (%d bytes)", path, n, len(line))
                epochs.truncated = True
                break
            raise InvalidInput(f"{path}:{n}: not valid JSON ({e.msg})") from e
        if not isinstance(record, dict):
            raise InvalidInput(f"{path}:{n}: expected a JSON object")
        if n == 1:
            if set(record) != {"header"} or not isinstance(record["header"], dict):
                raise InvalidInput(f"{path}:1: expected {{\"header\": {{...}}}}")
            header = record["header"]
        else:
            epochs.append(record)
    if header is None:
        raise InvalidInput(f"{path}: empty run log (no header line)")
    return header, epochs


# --------------------------------------------------------------------------- summary


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap angles (rad) to (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    return a - 2.0 * np.pi * np.ceil((a - np.pi) / (2.0 * np.pi))


def _points(value: Any, what: str, cols: int = 2) -> np.ndarray:
    """(n, >=cols) float array from a recorded list of points; (0, cols) when empty."""
    arr = np.asarray(value if value is not None else [], dtype=float)
    if arr.size == 0:
        return np.zeros((0, cols))
    if arr.ndim != 2 or arr.shape[1] < cols:
        raise InvalidInput(f"{what}: expected a list of points with >= {cols} coordinates")
    return arr


def _pair_distances(a: np.ndarray, b: np.ndarray | None = None, dim: int = 2) -> np.ndarray:
    """Centre distances (m) over the first ``dim`` coordinates: all i<j pairs of ``a``, or
    all of ``a`` x ``b``; flat."""
    if b is None:
        d = np.linalg.norm(a[:, None, :dim] - a[None, :, :dim], axis=-1)
        return d[np.triu_indices(len(a), 1)]
    return np.linalg.norm(a[:, None, :dim] - b[None, :, :dim], axis=-1).ravel()


def range_connected(positions: np.ndarray, comm_range: np.ndarray) -> bool:
    """True when the radio range graph over robots is connected: positions (n, 2) or (n, 3)
    m, comm_range (n,) m, edge iff d_ij <= min(b_i, b_j). Breadth-first search from robot
    0; a team of 0 or 1 robots is connected."""
    n = len(positions)
    if n <= 1:
        return True
    d = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
    adj = d <= np.minimum(comm_range[:, None], comm_range[None, :])
    seen = np.zeros(n, dtype=bool)
    seen[0] = True
    queue = deque([0])
    while queue:
        i = queue.popleft()
        for j in np.flatnonzero(adj[i] & ~seen):
            seen[j] = True
            queue.append(int(j))
    return bool(seen.all())


def shape_error(positions: np.ndarray, shape: np.ndarray) -> float | None:
    """Relative residual of the best similarity fit of ``shape`` (n, 2) onto ``positions``
    (n, 2), both m: with z and w the centred points as complex numbers, a = w^H z / w^H w
    (rotation and positive scale, no reflection) and the error is ||z - a w|| / ||z|| (the
    RMS residual over the RMS radius; dimensionless, in [0, 1]). None for a collapsed team
    (all robots at one point). For (n, 3) points (a 3-D team) the fit is a rotation about
    the vertical axis and one positive scale for all three axes (:func:`_shape_error_3d`)."""
    if positions.shape[1] == 3:
        return _shape_error_3d(positions, shape)
    z = positions[:, 0] + 1j * positions[:, 1]
    w = shape[:, 0] + 1j * shape[:, 1]
    z = z - z.mean()
    w = w - w.mean()
    zz = float(np.vdot(z, z).real)
    if zz <= 0.0:
        return None
    ww = float(np.vdot(w, w).real)
    a = np.vdot(w, z) / ww if ww > 0.0 else 0.0
    return float(np.linalg.norm(z - a * w) / math.sqrt(zz))


def _shape_error_3d(positions: np.ndarray, shape: np.ndarray) -> float | None:
    """shape_error for 3-D points: the best fit s R_z(phi) w of the centred shape w onto the
    centred positions p over yaw phi and scale s >= 0, residual over ||p||. The xy parts as
    complex numbers give the yaw's inner product |sum conj(w_xy) p_xy| at the best phi, the
    z parts add sum w_z p_z, and s = max(0, that sum / ||w||^2)."""
    p = positions - positions.mean(axis=0)
    w = shape - shape.mean(axis=0)
    pp = float((p * p).sum())
    if pp <= 0.0:
        return None
    ww = float((w * w).sum())
    a = np.vdot(w[:, 0] + 1j * w[:, 1], p[:, 0] + 1j * p[:, 1])
    scale = max(0.0, (abs(a) + float(w[:, 2] @ p[:, 2])) / ww) if ww > 0.0 else 0.0
    rot = a / abs(a) if abs(a) > 0.0 else 1.0
    xy = (w[:, 0] + 1j * w[:, 1]) * rot * scale
    fit = np.column_stack([xy.real, xy.imag, scale * w[:, 2]])
    return float(np.linalg.norm(p - fit) / math.sqrt(pp))


def targets_covered(poses: np.ndarray, fovs: Sequence[Mapping[str, float] | None],
                    targets: np.ndarray, dim: int = 2) -> bool:
    """True when every target (m, 2) lies in some robot's cone: poses (n, 3) [x, y, theta]
    (m, rad); robot i sees x when ||x - q_i|| <= range_i and the bearing
    atan2(dy, dx) - theta_i wrapped to (-pi, pi] is within [theta_min_i, theta_max_i]. With
    dim 3: targets (m, 3), poses [x, y, z, theta], the distance in space, the bearing in the
    horizontal plane, and the elevation atan2(dz, horizontal distance) within the fov's
    [phi_min, phi_max] (default every elevation)."""
    if len(targets) == 0:
        return True
    covered = np.zeros(len(targets), dtype=bool)
    for pose, fov in zip(poses, fovs):
        if fov is None:
            continue
        rel = targets[:, :dim] - pose[:dim]
        flat = np.hypot(rel[:, 0], rel[:, 1])
        dist = np.sqrt((rel * rel).sum(axis=1))
        bearing = wrap_angle(np.arctan2(rel[:, 1], rel[:, 0]) - pose[dim])
        seen = (dist <= fov["range"]) & (bearing >= fov["theta_min"]) & (bearing <= fov["theta_max"])
        if dim == 3:
            elev = np.arctan2(rel[:, 2], flat)
            seen &= (elev >= fov.get("phi_min", -math.pi / 2)) & (elev <= fov.get("phi_max", math.pi / 2))
        covered |= seen
    return bool(covered.all())


def _fraction(flags: Sequence[bool]) -> float | None:
    return float(np.mean(flags)) if len(flags) else None


def _min_or_none(*values: float | None) -> float | None:
    finite = [float(v) for v in values if v is not None and math.isfinite(v)]
    return min(finite) if finite else None


def _controlled(epoch: Mapping[str, Any], n: int) -> np.ndarray:
    """Mask of the robots under control in an epoch record (not ``applied`` = 'lost')."""
    applied = epoch.get("applied")
    if isinstance(applied, list) and len(applied) == n:
        return np.array([a != "lost" for a in applied], bool)
    return np.ones(n, bool)


def summarize(header: Mapping[str, Any], epochs: Sequence[Mapping[str, Any]],
              audit_contacts: int, audit_min: Mapping[str, float | None]) -> dict:
    """The content of ``summary.json``, from the recorded ground truth.

    audit_contacts: contacts the FCL audit counted over every world tick. audit_min: the
    audit's smallest distances (m), keys ``robot_robot`` and ``robot_obstacle`` (None or
    absent when unknown). Keys of the result:

    - ``epochs``: number of epochs; ``collisions``: ``audit_contacts``;
    - ``min_separation``: {``robot_robot``, ``robot_obstacle``} (m), the minimum over the
      recorded positions and ``audit_min``; null where there is no pair;
    - ``certified_fraction``: fraction of the epochs that had a plan (a status other than
      ``no_diagnostics``: in real time, an epoch whose diagnostics never reached the world)
      whose ``certified`` is true (the only controller claim used); ``unplanned_epochs``:
      the number of epochs without a plan (their robots held or continued; never certified);
      ``uncertified``: the epochs with a plan that were not certified, counted by their
      ``uncertified`` cause (UNCERTIFIED_CAUSES; ``unknown`` in a record without one);
    - ``range_connected_fraction``: fraction of epochs whose radio range graph (edge iff
      d_ij <= min(b_i, b_j)) over the robots under control is connected;
    - ``goal_error``: distance (m) of the centroid of the robots under control from ``goal``
      at the last epoch, null without a goal;
    - ``shape_error``: :func:`shape_error` of the robots under control at the last epoch
      (their rows of the shape), null without a shape;

    A robot is under control in an epoch unless its ``applied`` reason is ``lost`` (its agent
    had gone). Separations and collisions count every robot, lost ones included.
    - ``coverage_fraction``: fraction of epochs with every target inside some robot's cone
      (:func:`targets_covered`); null without targets or without any robot with a fov;
    - ``solve_ms``: {``median``, ``p90``, ``max``} over epochs with a number (null if none);
    - ``statuses``: number of epochs per ``status``;
    - ``reached``, ``stalled``: see :func:`_progress` (liveness, from the ground truth);
    - ``coverage_lost``: with targets, the spans [t0, t1] (s) in which some target was in no
      robot's cone, their total and the longest (s); null without targets.

    Fractions are null for a run of 0 epochs.
    """
    robots = list(header.get("robots") or [])
    D = int(header.get("dim") or 2)  # each robot row is (*position, heading)
    comm = np.array([float(r["comm_range"]) for r in robots], dtype=float)
    fovs = [r.get("fov") for r in robots]
    has_targets = bool(header.get("targets"))
    has_fov = any(f is not None for f in fovs)
    shape = header.get("shape")
    goal = header.get("goal")

    rr: list[float] = []
    ro: list[float] = []
    certified: list[bool] = []
    causes: Counter[str] = Counter()
    connected: list[bool] = []
    covered: list[bool] = []
    solve: list[float] = []
    statuses: Counter[str] = Counter()
    for e in epochs:
        where = f"epoch k={e.get('k')}"
        q = _points(e.get("robots"), f"{where}: robots")
        o = _points(e.get("obstacles"), f"{where}: obstacles")
        if len(robots) and len(q) != len(robots):
            raise InvalidInput(f"{where}: {len(q)} robots recorded, header has {len(robots)}")
        if len(q) >= 2:
            rr.append(float(_pair_distances(q, dim=D).min()))
        if len(q) and len(o):
            ro.append(float(_pair_distances(q, o, D).min()))
        if e.get("status") != NO_PLAN:
            certified.append(e.get("certified") is True)
            if not certified[-1]:
                causes[str(e.get("uncertified") or "unknown")] += 1
        on = _controlled(e, len(q))
        connected.append(range_connected(q[on, :D], comm[on]) if len(robots) else True)
        if has_targets and has_fov:
            if q.shape[1] < D + 1:
                raise InvalidInput(f"{where}: robots need their headings for coverage")
            covered.append(targets_covered(q, fovs, _points(e.get("targets"), f"{where}: targets", D), D))
        ms = e.get("solve_ms")
        if isinstance(ms, (int, float)) and not isinstance(ms, bool) and math.isfinite(ms):
            solve.append(float(ms))
        statuses[str(e.get("status"))] += 1

    last = _points(epochs[-1].get("robots"), "last epoch: robots") if epochs else None
    on = _controlled(epochs[-1], len(last)) if epochs else None
    goal_error = None
    if goal is not None and last is not None and on.any():
        goal_error = float(np.linalg.norm(last[on, :D].mean(axis=0) - np.asarray(goal, float)))
    shape_err = None
    if shape is not None and last is not None and len(last):
        s = _points(shape, "header: shape")
        if len(s) != len(last):
            raise InvalidInput(f"header: shape has {len(s)} points for {len(last)} robots")
        shape_err = shape_error(last[on, :D], s[on, :D]) if on.sum() >= 2 else None

    reached, stalled = _progress(header, epochs, goal_error, shape_err)
    lost_spans: list[list[float]] = []
    if has_targets and has_fov:
        step = float(header.get("dt") or 0.0)
        for e, ok in zip(epochs, covered):
            t = float(e.get("t", 0.0))
            if ok:
                continue
            if lost_spans and abs(lost_spans[-1][1] - t) <= 1e-6 * max(1.0, t):
                lost_spans[-1][1] = t + step
            else:
                lost_spans.append([t, t + step])
    return {
        "epochs": len(epochs),
        "collisions": int(audit_contacts),
        "min_separation": {
            "robot_robot": _min_or_none(min(rr) if rr else None, audit_min.get("robot_robot")),
            "robot_obstacle": _min_or_none(min(ro) if ro else None,
                                           audit_min.get("robot_obstacle")),
        },
        "certified_fraction": _fraction(certified),
        "unplanned_epochs": len(epochs) - len(certified),
        "uncertified": dict(sorted(causes.items())),
        "range_connected_fraction": _fraction(connected),
        "goal_error": goal_error,
        "shape_error": shape_err,
        "coverage_fraction": _fraction(covered) if has_targets and has_fov else None,
        "solve_ms": {
            "median": float(np.median(solve)) if solve else None,
            "p90": float(np.percentile(solve, 90)) if solve else None,
            "max": float(np.max(solve)) if solve else None,
        },
        "statuses": dict(statuses),
        "reached": reached,
        "stalled": stalled,
        "coverage_lost": None if not (has_targets and has_fov) else {
            "spans": lost_spans, "total_s": sum(b - a for a, b in lost_spans),
            "longest_s": max((b - a for a, b in lost_spans), default=0.0)},
    }


#: a tracked target counts as reached when covered in at least this fraction of the epochs
COVERAGE_REACHED = 0.95


def _progress(header: Mapping[str, Any], epochs: Sequence[Mapping[str, Any]],
              goal_error: float | None, shape_err: float | None) -> tuple[bool | None, dict | None]:
    """(reached, stalled) from the ground truth (docs/liveness.md).

    reached: at the last epoch the centroid of the robots under control is within the
    header's ``goal_tolerance`` of ``goal`` and the shape error is at most the liveness
    ``shape_tolerance`` (None with neither a goal nor a shape). stalled: None, or since when
    (``since``, s) neither the centroid's distance to the goal nor the formation's residual
    (shape error times RMS radius, m) dropped by ``min_progress`` until the end, for at
    least ``stall_time``, the goal not reached; with the coordinator's account of its last
    stalled epoch (``tight`` constraints and ``blocking`` pairs) where it gave one.
    """
    live = header.get("liveness") or {}
    tol = float(header.get("goal_tolerance") or 0.5)
    shape_tol = float(live.get("shape_tolerance", 0.1))
    goal, shape = header.get("goal"), header.get("shape")
    if (goal is None and shape is None) or header.get("follow"):
        return None, None  # nothing to reach, or a tracked target: judged by its coverage
    reached = None
    if goal_error is not None or shape_err is not None:
        reached = (goal_error is None or goal_error <= tol) and (shape_err is None or shape_err <= shape_tol)
    if reached or not epochs:
        return reached, None
    D = int(header.get("dim") or 2)
    stall_time = float(live.get("stall_time", 5.0))
    step = float(live.get("min_progress", 0.25))
    g_arr = None if goal is None else np.asarray(goal, float)
    s_arr = None if shape is None else _points(shape, "header: shape")
    best_g = best_s = math.inf
    best_t = None
    for e in epochs:
        q = _points(e.get("robots"), "robots")
        on = _controlled(e, len(q))
        if not on.any():
            continue
        p = q[on, :D]
        g = float(np.linalg.norm(p.mean(axis=0) - g_arr)) if g_arr is not None else math.inf
        r = math.inf
        if s_arr is not None and on.sum() >= 2:
            err = shape_error(p, s_arr[on, :D])
            if err is not None:
                r = err * float(np.sqrt(((p - p.mean(axis=0)) ** 2).sum(axis=1).mean()))
        t = float(e.get("t", 0.0))
        if best_t is None or g < best_g - step or r < best_s - step:
            best_g, best_s, best_t = g, r, t
    t_end = float(epochs[-1].get("t", 0.0)) + float(header.get("dt") or 0.0)
    if best_t is None or t_end - best_t < stall_time - 1e-9:
        return reached, None
    stalled: dict[str, Any] = {"since": best_t, "for_s": t_end - best_t}
    # windows the robots held for a late command since then (real time): a team the
    # commands do not reach in time stands still however free its way is
    span = [e for e in epochs if float(e.get("t", 0.0)) >= best_t - 1e-9]
    slots = sum(len(e.get("commanded") or ()) for e in span)
    stalled["late_fraction"] = sum(len(e.get("late") or ()) for e in span) / slots if slots else 0.0
    stalled["cause"] = "late commands" if stalled["late_fraction"] >= LATE_STALL else "blocked"
    claim = next((e.get("progress") for e in reversed(epochs)
                  if isinstance(e.get("progress"), dict) and e["progress"].get("stalled") is True), None)
    if claim is not None:
        stalled["tight"] = claim.get("tight") or []
        stalled["blocking"] = claim.get("blocking") or []
        stalled["coordinator_since"] = claim.get("since")
    return reached, stalled


#: a stall during which at least this fraction of the windows was late is put down to timing
LATE_STALL = 0.5


def stall_detail(summary: Mapping[str, Any]) -> str:
    """The stall of a summary in words (empty without one): since when, and why: the
    blocking pairs, or the late commands with the measured latency against the allowance
    (the printed outcome lines of `sdpteam run`, the world and `sdpteam check`)."""
    st = summary.get("stalled")
    if not st:
        return ""
    out = f"stalled since t={float(st.get('since') or 0.0):.1f} s"
    if st.get("cause") == "late commands":
        lat = summary.get("latency_s") or {}
        measured = "" if lat.get("p90") is None or lat.get("allowance") is None else (
            f": command latency p90 {1e3 * lat['p90']:.0f} ms against an allowance of "
            f"{1e3 * lat['allowance']:.0f} ms; raise [world] latency or lighten the machine")
        return out + f", {100 * float(st.get('late_fraction') or 0.0):.0f}% of the windows since late{measured}"
    blocking = st.get("blocking") if isinstance(st.get("blocking"), list) else []
    pairs = ", ".join(str(b.get("pair", "?")) for b in blocking[:3] if isinstance(b, Mapping))
    out += f", blocking {pairs}" if pairs else ""
    tight = st.get("tight") if isinstance(st.get("tight"), list) else []
    if "proximity" in tight:
        # DESIGN.md 1.3: lambda2 >= N - 1 bounds the sum of a robot's deficits, not each pair
        out += (", the proximity certificate tight: a robot near several obstacles at once "
                "is crowded though each pair is apart; a larger [controller] proximity_gain "
                "lets it closer")
    return out


#: a run in which at least this fraction of the windows was late is told its timing is off
LATE_ADVICE = 0.05


def timing_advice(summary: Mapping[str, Any]) -> str:
    """What to change when commands came late too often (empty otherwise): the measured
    latency against the allowance, and the settings that cover it. A late window runs a
    contingency the certificates cover for at most ``late_windows`` windows in a row."""
    frac = float(summary.get("late_fraction") or 0.0)
    if frac < LATE_ADVICE:
        return ""
    lat = summary.get("latency_s") or {}
    measured = "" if lat.get("p90") is None or lat.get("allowance") is None else (
        f" (command latency p90 {1e3 * lat['p90']:.0f} ms against an allowance of "
        f"{1e3 * lat['allowance']:.0f} ms)")
    return (f"{100 * frac:.0f}% of the windows were late{measured}: raise [world] latency above "
            f"the latency measured, raise [world] late_windows, or lighten the machine")


def outcome(summary: Mapping[str, Any]) -> str:
    """One of sdpteam.protocol.OUTCOMES for a summary: 'unsafe' with any contact or wrong
    certificate; else 'reached' (the goal and shape reached; with a tracked target and no
    waypoint: covered in at least COVERAGE_REACHED of the epochs); else 'stalled' (no
    progress for the liveness stall_time until the end); else 'unfinished'."""
    if summary.get("collisions") or summary.get("wrong_certificates"):
        return "unsafe"
    reached = summary.get("reached")
    cov = summary.get("coverage_fraction")
    if reached is None and cov is not None:
        reached = cov >= COVERAGE_REACHED
    if reached:
        return "reached"
    return "stalled" if summary.get("stalled") else "unfinished"
