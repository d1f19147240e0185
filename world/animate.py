"""An animation of a recorded run: ``sdpteam animate DIR`` writes ``DIR/run.gif``.

Each frame is one epoch of the log (world.record), drawn like the trajectory figure's
snapshots (world.figures): robots with their tolerance rings (radius p / 2: two rings
overlap exactly when the pair is inside its tolerance), the links in radio range, the sensor
cones, obstacles with their keep-out discs, targets, the goal, and each robot's trail over
the last ``TRAIL`` seconds. The title gives the time, the status and whether the epoch was
executed as certified; an epoch with a contact is titled in red. The axes are fixed over the
whole run. A long run is subsampled to at most ``max_frames`` frames, each shown for the
simulated time it stands for divided by ``speed``.

Frames are drawn with Matplotlib's Agg canvas (no pyplot) and written with Pillow, which
Matplotlib already depends on.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Wedge
from PIL import Image

from sdpteam.errors import InvalidInput
from sdpteam.world.figures import TOP, RunArrays, View, heading_ticks, links_in_range, run_arrays, views
from sdpteam.world.record import GIF_FILE, read_run

TRAIL = 3.0  # s of each robot's path drawn behind it


def frame_epochs(n_epochs: int, max_frames: int) -> list[int]:
    """The epochs drawn: every ``ceil(n / max_frames)``-th, and the last."""
    if n_epochs <= 0:
        return []
    step = max(1, math.ceil(n_epochs / max(1, max_frames)))
    ks = list(range(0, n_epochs, step))
    if ks[-1] != n_epochs - 1:
        ks.append(n_epochs - 1)
    return ks


def _limits(a: RunArrays, goal, pad: float, view: View = TOP) -> tuple:
    """The fixed (x, y) limits of ``view`` over the whole run: every body and the goal, ``pad``
    m around them."""
    hv = list(view.axes)
    pts = [arr.reshape(-1, arr.shape[-1])[:, hv] for arr in (a.poses, a.obstacles, a.targets) if arr.size]
    if goal is not None:
        pts.append(np.asarray([[goal[i] for i in hv]], float))
    allp = np.concatenate(pts) if pts else np.zeros((1, 2))
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    if not len(allp):
        allp = np.zeros((1, 2))
    lo, hi = allp.min(axis=0) - pad, allp.max(axis=0) + pad
    return (lo[0], hi[0]), (lo[1], hi[1])


def _draw_view(ax, a: RunArrays, k: int, trail: int, goal, view: View) -> None:
    """Epoch ``k`` of the run projected onto ``view`` (module docstring); sensor cones and
    unicycle headings (yaws) in the top view only."""
    poses, obst, targ, n, colors = a.poses, a.obstacles, a.targets, a.n, a.colors
    prox, comm, fovs, p_obs = a.proximity, a.comm_range, a.fovs, a.obstacle_proximity
    h, v = view.axes
    hv = list(view.axes)
    top = view == TOP
    q = poses[k]
    ok = np.all(np.isfinite(q[:, :a.dim]), axis=1)
    for i in range(n):
        tail = poses[max(0, k - trail): k + 1, i, hv]
        ax.plot(tail[:, 0], tail[:, 1], color=colors[i], lw=1.0, alpha=0.6)
    segs = [[q[i, hv], q[j, hv]] for i, j in links_in_range(q, comm, ok, a.dim)]
    if segs:
        ax.add_collection(LineCollection(segs, colors="tab:blue", linewidths=0.6, alpha=0.45))
    wedges = [Wedge((q[i, 0], q[i, 1]), f["range"] if math.isfinite(f["range"]) else 10.0,
                    math.degrees(q[i, -1] + f["theta_min"]), math.degrees(q[i, -1] + f["theta_max"]))
              for i, f in enumerate(fovs) if top and f is not None and ok[i] and math.isfinite(q[i, -1])]
    if wedges:
        ax.add_collection(PatchCollection(wedges, facecolor="gold", edgecolor="goldenrod",
                                          linewidths=0.5, alpha=0.18))
    rings = [Circle((q[i, h], q[i, v]), prox[i] / 2.0) for i in range(n) if ok[i] and prox[i] > 0]
    if rings:
        ax.add_collection(PatchCollection(rings, facecolor="none", edgecolor="0.2", linewidths=0.6))
    ax.scatter(q[ok, h], q[ok, v], s=14, c=[colors[i] for i in np.flatnonzero(ok)],
               edgecolors="k", linewidths=0.4, zorder=4)
    ticks = heading_ticks(q, a.ahead, ok) if top else []  # unicycles' headings
    if ticks:
        ax.add_collection(LineCollection(ticks, colors="k", linewidths=1.0, zorder=5))
    for j in range(obst.shape[1]):
        if np.all(np.isfinite(obst[k, j])):
            ax.add_patch(Circle(obst[k, j, hv], p_obs[j] if j < len(p_obs) else 0.0,
                                facecolor="0.6", edgecolor="0.2", lw=0.6, alpha=0.6))
    t = targ[k]
    fin = np.all(np.isfinite(t), axis=1)
    if fin.any():
        ax.scatter(t[fin, h], t[fin, v], marker="x", s=40, c="tab:red", linewidths=1.4, zorder=5)
    if goal is not None:
        ax.plot([goal[h]], [goal[v]], marker="*", ms=12, color="gold", markeredgecolor="k", ls="none")


def frame_figure(header: Mapping[str, Any], epochs: Sequence[Mapping[str, Any]], k: int, *,
                 arrays: RunArrays | None = None, width: float = 6.4) -> Figure:
    """The animation's frame of epoch ``k`` (module docstring) on an Agg canvas, ``width``
    inches wide, its height from the views' fixed limits; ``arrays``: the run's
    :func:`world.figures.run_arrays`, computed once by a caller drawing many frames."""
    a = arrays if arrays is not None else run_arrays(header, epochs)
    dt = float(header.get("dt") or 0.1)
    goal = header.get("goal")
    vs = views(a.dim)
    pad = 1.0 + (float(a.proximity.max()) if a.n else 0.0)
    limits = [_limits(a, goal, pad, view) for view in vs]
    heights = [min(max(width * (yl[1] - yl[0]) / max(xl[1] - xl[0], 1e-9), 3.0), 2.0 * width)
               for xl, yl in limits]
    fig = Figure(figsize=(width, sum(heights)), dpi=80)
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(1, 1, 1)] if len(vs) == 1 else \
        fig.subplots(len(vs), 1, gridspec_kw={"height_ratios": heights})
    e = epochs[k]
    bad = bool(e.get("contacts"))
    title = (f"{header.get('scenario') or 'run'}  t = {float(e.get('t', 0.0)):.1f} s  "
             f"{e.get('status')}, {'certified' if e.get('certified') else 'uncertified'}"
             + (f", {e.get('contacts')} contact(s)" if bad else ""))
    if len(vs) > 1:
        fig.suptitle(title, fontsize=9, color="tab:red" if bad else "black")
    trail = max(1, int(round(TRAIL / dt)))
    for ax, view, (xlim, ylim) in zip(axes, vs, limits):
        _draw_view(ax, a, k, trail, goal, view)
        if len(vs) == 1:
            ax.set_title(title, fontsize=9, color="tab:red" if bad else "black")
        else:
            ax.set_title(view.title, fontsize=8)
            ax.set_xlabel(view.labels[0], fontsize=7)
            ax.set_ylabel(view.labels[1], fontsize=7)
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal", adjustable="box")
        ax.tick_params(labelsize=7)
        ax.grid(True, lw=0.3, alpha=0.5)
    fig.tight_layout()
    return fig


def animate_run(dir: str | Path, path: str | Path | None = None, *, max_frames: int = 200,
                speed: float = 1.0, width: float = 6.4) -> Path:
    """Write the run's animation (module docstring) to ``path`` (default DIR/run.gif) and
    return it. ``speed``: times the simulated pace (> 0)."""
    if not speed > 0:
        raise InvalidInput(f"speed must be > 0, got {speed}")
    d = Path(dir)
    header, epochs = read_run(d)
    out = Path(path) if path is not None else d / GIF_FILE
    ks = frame_epochs(len(epochs), max_frames)
    if not ks:
        raise InvalidInput(f"{d}: the run has no epochs to animate")
    a = run_arrays(header, epochs)
    dt = float(header.get("dt") or 0.1)
    images = []
    for k in ks:
        fig = frame_figure(header, epochs, k, arrays=a, width=width)
        fig.canvas.draw()
        rgba = np.asarray(fig.canvas.buffer_rgba())
        images.append(Image.fromarray(rgba[..., :3].copy()).convert("P", palette=Image.ADAPTIVE))
    step = ks[1] - ks[0] if len(ks) > 1 else 1
    ms = max(20, int(round(1000 * step * dt / speed)))
    images[0].save(out, save_all=True, append_images=images[1:], duration=ms, loop=0)
    return out
