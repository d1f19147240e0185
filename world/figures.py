"""Figures of a recorded run, in the style of the paper's Figs. 2-4.

:func:`plot_run` reads a run directory (:mod:`world.record`) and writes

- ``trajectories.png``: robot trajectories, the goal (star), obstacle paths (dashed) and a
  few snapshots of the team: robots as dots inside discs of radius p_i / 2 (two equal
  discs overlap exactly when the pair is inside its tolerance), radio links within range
  (d_ij <= min(b_i, b_j)) as thin lines, sensor cones as wedges, obstacles as discs of
  radius p_j (the keep-out zone of robot centres when p_j >= p_i), targets as crosses.
  A 3-D run (header ``dim`` 3) gets two panels drawn by the same code, each a projection:
  a top view (x-y) above a side view (x-z); a sphere of radius r projects to a disc of
  radius r, and the links are those within range in 3-D, drawn projected.
- ``timeseries.png``: the objective terms, the formation's scale (alpha, its caps and the
  team's size from ground truth) where it is free, and the Fiedler values lambda2 of the
  proximity, network and coverage graphs against time, in stacked panels, with the thresholds
  (proximity: n + m - 1; network / coverage: the header's ``controller`` epsilons), and
  with a goal or shape a progress panel: the goal distance and shape error from ground
  truth (in 3-D from the 3-D positions), the coordinator's relaxed modes (shrunk, column,
  lanes) and its stalls.

:func:`trajectory_figure` and :func:`timeseries_figure` build the figures without writing
them.

Matplotlib is used through :class:`matplotlib.figure.Figure` and the Agg canvas only, so no
global state (pyplot, the backend) is touched.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Wedge

from sdpteam.errors import InvalidInput
from sdpteam.world.record import TIMESERIES_FILE, TRAJECTORIES_FILE, read_run, shape_error

log = logging.getLogger(__name__)

LAMBDA2_KEYS = ("proximity", "network", "coverage")


# m around the team's paths, targets and goal that a trajectory figure shows
VIEW_ROOM = 3.0


def run_dim(header: Mapping[str, Any]) -> int:
    """The dimension of a run's positions: the header's ``dim``, 2 (planar) where absent."""
    dim = int(header.get("dim") or 2)
    if dim not in (2, 3):
        raise InvalidInput(f"run header: dim must be 2 or 3, got {dim}")
    return dim


@dataclass(frozen=True)
class View:
    """A panel's projection: the coordinates (0: x, 1: y, 2: z) along its horizontal and
    vertical axes."""

    name: str
    axes: tuple[int, int]

    @property
    def labels(self) -> tuple[str, str]:
        return f"{'xyz'[self.axes[0]]} [m]", f"{'xyz'[self.axes[1]]} [m]"

    @property
    def title(self) -> str:
        return f"{self.name} view ({'xyz'[self.axes[0]]}-{'xyz'[self.axes[1]]})"


TOP = View("top", (0, 1))
SIDE = View("side", (0, 2))


def views(dim: int) -> tuple[View, ...]:
    """The panels of a run of dimension ``dim``: the plane, or a top and a side view."""
    return (TOP,) if dim == 2 else (TOP, SIDE)


def _stack(epochs: Sequence[Mapping[str, Any]], key: str, cols: int) -> np.ndarray:
    """(K, n, cols) array of a per-epoch list of points; n is the largest count recorded
    (epochs with fewer rows are padded with NaN)."""
    rows = []
    for e in epochs:
        r = np.asarray(e.get(key) or [], dtype=float)
        rows.append(r.reshape(len(r), -1) if r.size else np.zeros((0, cols)))
    n = max((len(r) for r in rows), default=0)
    out = np.full((len(epochs), n, cols), np.nan)
    for k, r in enumerate(rows):
        if len(r):
            out[k, : len(r), : min(cols, r.shape[1])] = r[:, :cols]
    return out


def _series(epochs: Sequence[Mapping[str, Any]], *path: str) -> np.ndarray:
    """Float series of ``epoch[path[0]][path[1]]...`` with NaN where absent or null."""
    out = np.full(len(epochs), np.nan)
    for k, e in enumerate(epochs):
        v: Any = e
        for p in path:
            v = v.get(p) if isinstance(v, Mapping) else None
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            out[k] = float(v)
    return out


def _snapshots(n_epochs: int, count: int = 5) -> list[int]:
    """Up to ``count`` epoch indices evenly spread over the run, first and last included."""
    if n_epochs == 0:
        return []
    return sorted({int(round(x)) for x in np.linspace(0, n_epochs - 1, min(count, n_epochs))})


#: a team at least this large is drawn so that it stays readable: snapshots only where the
#: team has moved clear of the one before, and links in range in the last snapshot only
LARGE_TEAM = 30


def _apart(poses: np.ndarray, snaps: list[int], dim: int = 2) -> list[int]:
    """Of the snapshots ``snaps`` (first and last kept), those whose team centroid is at least
    the team's diameter from the last one kept, so that the snapshots of a large team do not
    overlap into one mesh (poses (K, n, dim + 1), positions first)."""
    if len(snaps) <= 2:
        return snaps
    def centre(k):
        q = poses[k, :, :dim]
        return np.nanmean(q, axis=0)
    def size(k):
        q = poses[k, :, :dim]
        ok = np.all(np.isfinite(q), axis=1)
        return float(np.ptp(q[ok], axis=0).max()) if ok.sum() > 1 else 0.0
    kept = [snaps[0]]
    for k in snaps[1:-1]:
        if np.linalg.norm(centre(k) - centre(kept[-1])) >= max(size(k), size(kept[-1])):
            kept.append(k)
    last = snaps[-1]
    if len(kept) > 1 and np.linalg.norm(centre(last) - centre(kept[-1])) < max(size(last), size(kept[-1])):
        kept.pop()  # the last snapshot matters most: it replaces one it would overlap
    return kept + [last]


def _colors(n: int) -> list:
    """n distinct RGBA colours, one per robot."""
    cmap = colormaps["tab10" if n <= 10 else "turbo"]
    return [cmap(i % 10) if n <= 10 else cmap(i / max(n - 1, 1)) for i in range(n)]


def _per_robot(robots_h: Sequence[Mapping[str, Any]], key: str, n: int) -> np.ndarray:
    """(n,) float array of a header robot field; 0 for robots the header does not list."""
    values = [float(r.get(key) or 0.0) for r in robots_h][:n]
    return np.array(values + [0.0] * (n - len(values)))


@dataclass(frozen=True)
class RunArrays:
    """A run's bodies as arrays, for drawing: poses (K, n, dim + 1) (the position, then the
    heading: x, y, theta or x, y, z, theta), obstacles (K, m, dim) and targets (K, l, dim)
    per epoch (NaN where absent), and per robot its colour, proximity, radio range and field
    of view; each obstacle's proximity; ``dim`` the run's (2 or 3)."""

    poses: np.ndarray
    obstacles: np.ndarray
    targets: np.ndarray
    colors: list
    proximity: np.ndarray
    comm_range: np.ndarray
    fovs: list
    obstacle_proximity: list
    ahead: np.ndarray  # a unicycle's axle_offset (0: holonomic)
    dim: int = 2

    @property
    def n(self) -> int:
        return self.poses.shape[1]


def heading_ticks(q: np.ndarray, ahead: np.ndarray, ok: np.ndarray) -> list:
    """Segments in the x-y plane from each unicycle's axle centre to the point the controller
    moves (poses ``q`` (n, 3) or (n, 4), the heading last; axle offsets ``ahead`` (n,), 0 for
    holonomic robots; ``ok``: drawable)."""
    return [[q[i, :2], q[i, :2] + ahead[i] * np.array([math.cos(q[i, -1]), math.sin(q[i, -1])])]
            for i in range(len(q)) if ok[i] and ahead[i] > 0 and math.isfinite(q[i, -1])]


def links_in_range(q: np.ndarray, comm: np.ndarray, ok: np.ndarray, dim: int) -> list[tuple[int, int]]:
    """The pairs (a, b), a < b, of drawable (``ok``) robots within radio range: the distance
    of their positions (the first ``dim`` columns of the poses ``q``, m) at most
    min(comm_a, comm_b). A 3-D pair is judged in 3-D, whatever view draws it."""
    n = len(q)
    # hypot.reduce: hypot(dx, dy) for a planar pair, hypot(hypot(dx, dy), dz) for a 3-D one
    return [(a, b) for a in range(n) for b in range(a + 1, n)
            if ok[a] and ok[b] and np.hypot.reduce(q[a, :dim] - q[b, :dim]) <= min(comm[a], comm[b])]


def run_arrays(header: Mapping[str, Any], epochs: Sequence[Mapping[str, Any]]) -> RunArrays:
    robots_h = list(header.get("robots") or [])
    dim = run_dim(header)
    poses = _stack(epochs, "robots", dim + 1)
    n = poses.shape[1]
    return RunArrays(
        poses=poses, obstacles=_stack(epochs, "obstacles", dim), targets=_stack(epochs, "targets", dim),
        colors=_colors(n), proximity=_per_robot(robots_h, "proximity", n),
        comm_range=_per_robot(robots_h, "comm_range", n),
        fovs=[r.get("fov") for r in robots_h] + [None] * max(0, n - len(robots_h)),
        obstacle_proximity=[float(o.get("proximity", 0.0)) for o in header.get("obstacles") or []],
        ahead=np.array([float(r.get("axle_offset") or 0.0) if r.get("kinematics") == "unicycle" else 0.0
                        for r in robots_h] + [0.0] * max(0, n - len(robots_h))),
        dim=dim)


def _run_title(header: Mapping[str, Any], a: RunArrays, n_epochs: int) -> str:
    return (f"{header.get('scenario') or 'run'}: {a.n} robots, {a.obstacles.shape[1]} obstacles, "
            f"{a.targets.shape[1]} targets, {n_epochs} epochs")


def _draw_trajectories(ax: Axes, header: Mapping[str, Any],
                       epochs: Sequence[Mapping[str, Any]], view: View = TOP) -> None:
    """Draw the run (module docstring) projected onto ``view``: the planar figure's one
    panel, or one of a 3-D run's. Sensor cones and unicycle headings (yaws) are drawn in the
    top view only, the legend too."""
    arr = run_arrays(header, epochs)
    poses, obst, targ, n, colors = arr.poses, arr.obstacles, arr.targets, arr.n, arr.colors
    prox, comm, fovs, p_obs, ahead = arr.proximity, arr.comm_range, arr.fovs, arr.obstacle_proximity, arr.ahead
    dim = arr.dim
    h, v = view.axes  # the coordinates along the panel's horizontal and vertical axes
    hv = list(view.axes)
    top = view == TOP
    large = n >= LARGE_TEAM
    snaps = _snapshots(len(epochs), 9 if large else 5)
    if large:
        snaps = _apart(poses, snaps, dim)
    handles: list = []

    for i in range(n):
        ax.plot(poses[:, i, h], poses[:, i, v], color=colors[i], lw=0.6 if large else 1.2, zorder=2)
    if n:
        handles.append(Line2D([], [], color="0.3", lw=1.2, label="robot paths"))
    for j in range(obst.shape[1]):
        ax.plot(obst[:, j, h], obst[:, j, v], color="0.35", ls="--", lw=1.0, zorder=1)
    if obst.shape[1]:
        handles.append(Line2D([], [], color="0.35", ls="--", lw=1.0, label="obstacle paths"))
    for j in range(targ.shape[1]):
        ax.plot(targ[:, j, h], targ[:, j, v], color="tab:red", ls=":", lw=0.9, zorder=1)

    for s_i, k in enumerate(snaps):
        fade = 0.35 + 0.65 * (s_i + 1) / len(snaps)
        q = poses[k]
        ok = np.all(np.isfinite(q[:, :dim]), axis=1)
        # radio links within range in the run's space, drawn projected (a large team: in the
        # last snapshot only)
        pairs = links_in_range(q, comm, ok, dim) if not large or k == snaps[-1] else []
        segs = [[q[a, hv], q[b, hv]] for a, b in pairs]
        if segs:
            ax.add_collection(LineCollection(segs, colors="tab:blue", linewidths=0.6,
                                             alpha=0.45 * fade, zorder=2))
        # sensor cones
        wedges, wcolors = [], []
        for i in range(n if top else 0):
            f = fovs[i]
            if f is None or not ok[i] or not math.isfinite(q[i, -1]):
                continue
            wedges.append(Wedge((q[i, 0], q[i, 1]), f["range"],
                                math.degrees(q[i, -1] + f["theta_min"]),
                                math.degrees(q[i, -1] + f["theta_max"])))
            wcolors.append(colors[i])
        if wedges:
            ax.add_collection(PatchCollection(wedges, facecolor=wcolors, edgecolor=wcolors,
                                              linewidths=0.5, alpha=0.10 * fade, zorder=1))
        # robots: proximity discs and centres
        discs = [Circle((q[i, h], q[i, v]), prox[i] / 2.0)
                 for i in range(n) if ok[i] and prox[i] > 0]
        if discs:
            ax.add_collection(PatchCollection(discs, facecolor="none", edgecolor="0.2",
                                              linewidths=0.6, alpha=fade, zorder=3))
        ax.scatter(q[ok, h], q[ok, v], s=14, c=[colors[i] for i in np.flatnonzero(ok)],
                   edgecolors="k", linewidths=0.4, alpha=fade, zorder=4)
        ticks = heading_ticks(q, ahead, ok) if top else []
        if ticks:
            ax.add_collection(LineCollection(ticks, colors="k", linewidths=1.0, alpha=fade, zorder=5))
        # obstacles: keep-out discs
        o = obst[k]
        for j in range(o.shape[0]):
            if np.all(np.isfinite(o[j])):
                ax.add_patch(Circle(o[j, hv], p_obs[j] if j < len(p_obs) else 0.0, facecolor="0.6",
                                    edgecolor="0.2", lw=0.6, alpha=0.5 * fade, zorder=2))
        # targets
        t = targ[k]
        fin = np.all(np.isfinite(t), axis=1)
        if fin.any():
            ax.scatter(t[fin, h], t[fin, v], marker="x", s=30, c="tab:red", linewidths=1.2,
                       alpha=fade, zorder=5)
        if n and ok.any():
            c = q[ok][:, hv].mean(axis=0)
            above = q[ok, v].max() + (prox.max() if len(prox) else 0.0)
            ax.annotate(f"t={epochs[k].get('t', float('nan')):.3g}s", (c[0], above),
                        xytext=(0, 4), textcoords="offset points", ha="center", fontsize=7,
                        color="0.2", zorder=6,
                        bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none",
                              "alpha": 0.7})

    # robots whose agent went away: a cross where each was lost
    lost_at = {}
    for k, e in enumerate(epochs):
        for i, a in enumerate(e.get("applied") or []):
            if a == "lost" and i < n and i not in lost_at:
                lost_at[i] = k
    for i, k in lost_at.items():
        ax.plot([poses[k, i, h]], [poses[k, i, v]], marker="X", ms=11, color=colors[i],
                markeredgecolor="k", ls="none", zorder=6)
    if n:
        handles.append(Line2D([], [], marker="o", ls="none", color="0.5", markeredgecolor="k",
                              markersize=4, label="robots (ring: p/2)"))
    if lost_at:
        handles.append(Line2D([], [], marker="X", ls="none", color="0.5", markeredgecolor="k",
                              markersize=8, label="lost (agent gone), held there"))
    if (ahead > 0).any():
        handles.append(Line2D([], [], color="k", lw=1.0, label="heading, to the controlled point"))
    if any(f is not None for f in fovs):
        handles.append(Line2D([], [], color="0.5", lw=6, alpha=0.3, label="sensor cones"))
    if n:
        handles.append(Line2D([], [], color="tab:blue", lw=0.8, alpha=0.6, label="links in range"))
    if obst.shape[1]:
        handles.append(Line2D([], [], marker="o", ls="none", color="0.6", markeredgecolor="0.2",
                              markersize=8, label="obstacles (p)"))
    if targ.shape[1]:
        handles.append(Line2D([], [], marker="x", ls="none", color="tab:red", label="targets"))
    goal = header.get("goal")
    if goal is not None:
        ax.plot([goal[h]], [goal[v]], marker="*", ms=14, color="gold", markeredgecolor="k",
                ls="none", zorder=2.5)
        handles.append(Line2D([], [], marker="*", ls="none", ms=10, color="gold",
                              markeredgecolor="k", label="goal"))

    floor = header.get("floor")
    if floor is not None and view == SIDE:  # the ground (the robots' centres stay p/2 above it)
        ax.axhspan(float(floor) - 0.5, float(floor), color="tab:brown", alpha=0.2, lw=0, zorder=0)
        ax.axhline(float(floor), color="tab:brown", lw=1.2, zorder=1)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.margins(0.05)
    # the view is the team's: its paths, the targets and the goal, with room for the
    # obstacles near them (an obstacle that drives far off leaves the view, its path clipped)
    pts = [poses[:, :, hv].reshape(-1, 2), targ[:, :, hv].reshape(-1, 2)]
    if goal is not None:
        pts.append(np.array([[goal[h], goal[v]]], float))
    pts = np.concatenate(pts)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts):
        room = VIEW_ROOM + (max(p_obs) if p_obs else 0.0)
        lo, hi = pts.min(axis=0) - room, pts.max(axis=0) + room
        x0, x1 = ax.get_xlim()
        y0, y1 = ax.get_ylim()
        if x0 < lo[0] or x1 > hi[0] or y0 < lo[1] or y1 > hi[1]:
            ax.set_aspect("equal", adjustable="box")  # the limits are kept, the box follows
            ax.set_xlim(max(x0, lo[0]), min(x1, hi[0]))
            ax.set_ylim(max(y0, lo[1]), min(y1, hi[1]))
    ax.set_xlabel(view.labels[0])
    ax.set_ylabel(view.labels[1])
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_title(_run_title(header, arr, len(epochs)) if dim == 2 else
                 view.title + (f", the floor at z = {float(floor):g} m" if floor is not None and view == SIDE else ""),
                 fontsize=10)
    if handles and top:
        ax.legend(handles=handles, loc="best", fontsize=7, framealpha=0.8)


def trajectory_figure(header: Mapping[str, Any], epochs: Sequence[Mapping[str, Any]]) -> Figure:
    """The trajectory figure (module docstring) on an Agg canvas: one panel for a planar run;
    for a 3-D run a top view (x-y) above a side view (x-z), titled with the run."""
    vs = views(run_dim(header))
    fig = Figure(figsize=(8.0, 7.0 if len(vs) == 1 else 10.0), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    for i, view in enumerate(vs):
        _draw_trajectories(fig.add_subplot(len(vs), 1, i + 1), header, epochs, view)
    if len(vs) > 1:
        fig.suptitle(_run_title(header, run_arrays(header, epochs), len(epochs)), fontsize=10)
    return fig


def _uncertified_spans(ax: Axes, t: np.ndarray, epochs: Sequence[Mapping[str, Any]],
                       dt: float) -> bool:
    """Shade epochs whose ``certified`` is explicitly false; True if any were shaded."""
    bad = np.array([e.get("certified") is False for e in epochs], dtype=bool)
    k = 0
    any_bad = False
    while k < len(bad):
        if bad[k]:
            start = k
            while k + 1 < len(bad) and bad[k + 1]:
                k += 1
            ax.axvspan(t[start], t[k] + dt, color="tab:red", alpha=0.12, lw=0)
            any_bad = True
        k += 1
    return any_bad


_MODE_COLOURS = {"shrunk": "tab:olive", "column": "tab:green", "lanes": "tab:purple"}


def _progress_series(header: Mapping[str, Any], epochs: Sequence[Mapping[str, Any]]) -> dict:
    """The ground truth's distance of the centroid from the goal (m) and shape error per
    epoch, where the header has a goal or a shape; {} otherwise. Both from the run's
    positions: x-y, or x-y-z for a 3-D run."""
    out: dict[str, np.ndarray] = {}
    goal, shape = header.get("goal"), header.get("shape")
    dim = run_dim(header)
    poses = _stack(epochs, "robots", dim + 1)[:, :, :dim]
    if goal is not None and poses.shape[1]:
        centroid = np.nanmean(poses, axis=1)
        out["goal distance [m]"] = np.linalg.norm(centroid - np.asarray(goal, float)[:dim], axis=1)
    if shape is not None and poses.shape[1] >= 2 and len(shape) == poses.shape[1]:
        s = np.asarray(shape, float)[:, :dim]
        out["shape error"] = np.array([np.nan if not np.isfinite(q).all() else (shape_error(q, s) or 0.0)
                                       for q in poses])
    return out


def _draw_progress(ax: Axes, t: np.ndarray, dt: float, epochs: Sequence[Mapping[str, Any]],
                   series: Mapping[str, np.ndarray]) -> None:
    """Liveness: the goal distance and shape error from ground truth; the spans of the
    coordinator's relaxed modes (shrunk, column, lanes) as coloured bands along the top and
    its stalls hatched."""
    for label, v in series.items():
        if label == "shape error":
            ax2 = ax.twinx()
            ax2.plot(t, v, color="tab:gray", lw=1.0, ls="--", label=label)
            ax2.set_ylabel("shape error", fontsize=8)
            ax2.set_ylim(0, 1.05)
        else:
            ax.plot(t, v, color="tab:blue", lw=1.2, label=label)
    ax.set_ylabel("goal\ndistance [m]" if "goal distance [m]" in series else "progress")
    prog = [e.get("progress") if isinstance(e.get("progress"), Mapping) else {} for e in epochs]
    modes = ["shrunk" if p.get("shrunk") else p.get("mode") for p in prog]
    seen = set()
    for k, m in enumerate(modes):
        if m in _MODE_COLOURS:
            ax.axvspan(t[k], t[k] + dt, ymin=0.92, ymax=1.0, color=_MODE_COLOURS[m], lw=0,
                       label=None if m in seen else m)
            seen.add(m)
        if prog[k].get("stalled"):
            ax.axvspan(t[k], t[k] + dt, color="tab:orange", alpha=0.15, lw=0,
                       label=None if "stalled" in seen else "stalled")
            seen.add("stalled")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper right", fontsize=7, ncol=4)


def _team_scale(header: Mapping[str, Any], epochs: Sequence[Mapping[str, Any]]) -> np.ndarray | None:
    """The formation's size from ground truth per epoch: the RMS distance of the robots from
    their centroid over that of the shape's points from theirs (the scale alpha the team
    would have if it were exactly in shape); None without a shape."""
    shape = header.get("shape")
    dim = run_dim(header)
    poses = _stack(epochs, "robots", dim + 1)[:, :, :dim]
    if shape is None or poses.shape[1] < 2 or len(shape) != poses.shape[1]:
        return None
    s = np.asarray(shape, float)[:, :dim]
    ref = float(np.sqrt(((s - s.mean(axis=0)) ** 2).sum(axis=1).mean()))
    if not ref > 0:
        return None
    return np.sqrt(((poses - np.nanmean(poses, axis=1, keepdims=True)) ** 2).sum(axis=2).mean(axis=1)) / ref


def _draw_scale(ax: Axes, t: np.ndarray, dt: float, header: Mapping[str, Any],
                epochs: Sequence[Mapping[str, Any]], style: Mapping[str, Any]) -> None:
    """The formation's scale (the paper's Fig. 2(c)-(d)): the controller's alpha, its cap
    (``max_scale``), the liveness layer's cap where it shrinks the formation, and the
    team's size from ground truth in the same units."""
    ax.plot(t, _series(epochs, "terms", "scale"), lw=1.4, color="tab:red", label="scale alpha", **style)
    size = _team_scale(header, epochs)
    if size is not None:
        ax.plot(t, size, lw=1.0, color="tab:gray", ls="--", label="team size / shape size (ground truth)")
    cap = (header.get("controller") or {}).get("max_scale")
    if isinstance(cap, (int, float)) and math.isfinite(cap):
        ax.axhline(cap, color="black", ls=":", lw=1.0, label=f"max_scale {cap:g}")
    shrunk = np.array([p.get("shrunk") if isinstance(p, Mapping) and isinstance(p.get("shrunk"), (int, float))
                       else np.nan for p in (e.get("progress") for e in epochs)], dtype=float)
    if np.isfinite(shrunk).any():
        ax.step(t, shrunk, where="post", color="tab:olive", lw=1.2, label="shrunk to pass (liveness cap)")
    ax.set_ylabel("formation\nscale")
    ax.set_ylim(bottom=0)
    ax.legend(loc="best", fontsize=7, ncol=2)


def _draw_timeseries(fig: Figure, header: Mapping[str, Any],
                     epochs: Sequence[Mapping[str, Any]]) -> None:
    t = _series(epochs, "t")
    if np.all(np.isnan(t)):
        t = np.arange(len(epochs), dtype=float)
    dt = float(header.get("dt") or 0.0)
    terms: list[str] = []
    for e in epochs:
        for key in (e.get("terms") or {}):
            if key not in terms:
                terms.append(key)
    lam = {key: _series(epochs, "lambda2", key) for key in LAMBDA2_KEYS}
    lam = {key: v for key, v in lam.items() if np.isfinite(v).any()}
    controller = header.get("controller") or {}
    n_nodes = len(header.get("robots") or []) + len(header.get("obstacles") or [])
    thresholds = {"proximity": float(n_nodes - 1) if n_nodes else None,
                  "network": controller.get("network_epsilon"),
                  "coverage": controller.get("coverage_epsilon")}

    progress = _progress_series(header, epochs)
    scale = "scale" in terms  # a variable, not a cost: its own panel, with its caps
    terms = [k for k in terms if k != "scale"]
    panels = ((["terms"] if terms else []) + (["scale"] if scale else []) + list(lam)
              + (["progress"] if progress else []))
    if not panels:
        ax = fig.add_subplot(1, 1, 1)
        ax.text(0.5, 0.5, "no objective terms or lambda2 recorded", ha="center", va="center",
                transform=ax.transAxes)
        ax.set_xlabel("t [s]")
        return
    fig.set_size_inches(8.0, 1.0 + 1.8 * len(panels))
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    shaded = False
    style = {"marker": "o", "ms": 3} if len(epochs) < 3 else {}
    for ax, panel in zip(axes, panels):
        if panel == "progress":
            _draw_progress(ax, t, dt, epochs, progress)
        elif panel == "scale":
            _draw_scale(ax, t, dt, header, epochs, style)
        elif panel == "terms":
            for key in terms:
                ax.plot(t, _series(epochs, "terms", key), lw=1.2, label=key, **style)
            ax.set_ylabel("objective\nterms")
            ax.legend(loc="best", fontsize=7, ncol=min(len(terms), 4))
        else:
            ax.plot(t, lam[panel], lw=1.2, color="tab:blue", label=f"lambda2 ({panel})", **style)
            # per-epoch thresholds where recorded (the proximity threshold N - 1 changes with
            # the number of obstacles sensed); otherwise the header's constant
            per_epoch = _series(epochs, "certificates", panel, "threshold")
            thr = thresholds.get(panel)
            if np.isfinite(per_epoch).any():
                ax.step(t, per_epoch, where="post", color="tab:red", ls="--", lw=1.0,
                        label="threshold")
            elif isinstance(thr, (int, float)) and math.isfinite(thr):
                ax.axhline(thr, color="tab:red", ls="--", lw=1.0, label=f"threshold {thr:.3g}")
            ax.set_ylabel(f"$\\lambda_2$ {panel}")
            ax.legend(loc="best", fontsize=7)
        shaded = _uncertified_spans(ax, t, epochs, dt) or shaded
        ax.grid(True, lw=0.3, alpha=0.5)
    if shaded:
        axes[0].set_title("shaded: epochs not certified", fontsize=8, color="tab:red", loc="right")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"{header.get('scenario') or 'run'}: objective and Fiedler values", fontsize=10)


def timeseries_figure(header: Mapping[str, Any], epochs: Sequence[Mapping[str, Any]]) -> Figure:
    """The time-series figure (module docstring) on an Agg canvas."""
    fig = Figure(figsize=(8.0, 4.0), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    _draw_timeseries(fig, header, epochs)
    return fig


def plot_run(dir: str | Path) -> list[Path]:
    """Write ``trajectories.png`` and ``timeseries.png`` into the run directory ``dir`` and
    return their paths. Works for planar and 3-D runs, runs without obstacles, targets, goal
    or diagnostics and a single epoch; a run of 0 epochs gives empty axes."""
    dir = Path(dir)
    header, epochs = read_run(dir)
    out: list[Path] = []
    for name, figure in ((TRAJECTORIES_FILE, trajectory_figure), (TIMESERIES_FILE, timeseries_figure)):
        path = dir / name
        figure(header, epochs).savefig(path)
        out.append(path)
    log.info("wrote %s", ", ".join(str(p) for p in out))
    return out
