"""world.figures: the figures are written and are sane PNGs for every kind of run."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from sdpteam.world.figures import TIMESERIES_FILE, TRAJECTORIES_FILE, plot_run
from sdpteam.world.record import RunWriter

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) in pixels from the IHDR chunk; asserts the PNG signature."""
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def tracking_run(path: Path, epochs: int = 90, obstacles: bool = True, targets: bool = True,
                 goal: bool = False, fov: bool = True) -> Path:
    """A hand-made run like the paper's scenario 2: four robots with cones caging a target
    that moves right, through a passage of two static obstacles, past a moving obstacle."""
    dt = 0.2
    fov_d = {"range": 5.0, "theta_min": -math.pi / 9, "theta_max": math.pi / 9} if fov else None
    corners = np.array([[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]])
    header = {
        "scenario": "hand_made_tracking", "dt": dt,
        "robots": [{"id": f"r{i}", "proximity": 0.3, "comm_range": 6.0, "max_speed": 1.0,
                    "fov": fov_d} for i in range(4)],
        "obstacles": ([{"id": "wall_s", "proximity": 1.0}, {"id": "wall_n", "proximity": 1.0},
                       {"id": "mover", "proximity": 0.6}] if obstacles else []),
        "targets": [{"id": "t0"}] if targets else [],
        "shape": corners.tolist(),
        "goal": [14.0, 0.0] if goal else None,
        "controller": {"network_epsilon": 0.1, "coverage_epsilon": 0.15},
    }
    with RunWriter(path, header) as w:
        for k in range(epochs):
            t = k * dt
            centre = np.array([0.6 * t, 0.3 * math.sin(0.3 * t)])
            squeeze = 1.0 - 0.4 * math.exp(-((centre[0] - 8.0) ** 2) / 4.0)  # narrow in the gap
            q = centre + squeeze * corners
            heading = np.arctan2(centre[1] - q[:, 1], centre[0] - q[:, 0])
            record = {
                "k": k, "t": t,
                "robots": np.column_stack([q, heading]),
                "obstacles": ([[8.0, -3.6], [8.0, 3.6], [5.0 + 0.15 * t, 7.0 - 0.5 * t]]
                              if obstacles else []),
                "targets": [centre.tolist()] if targets else [],
                "lambda2": {"proximity": (6.0 if obstacles else 3.0) + 0.4 * squeeze,
                            "network": 1.5 * squeeze,
                            "coverage": (0.2 + 0.1 * squeeze) if targets and fov else None},
                "status": "optimal" if k % 17 else "uncertified_hold",
                "certified": bool(k % 17),
                "solve_ms": 8.0 + 2.0 * math.sin(k),
                "terms": {"shape": 0.5 * (1 - squeeze) ** 2, "goal": math.exp(-0.1 * t),
                          "coverage_t": 0.25 + 0.05 * squeeze},
            }
            w.write_epoch(record)
    return path


def formation_run(path: Path, epochs: int = 40, lost_at: int | None = None) -> Path:
    """A hand-made run like scenario 1: five robots, no obstacles, no targets, to a goal.
    lost_at: from this epoch r4's agent is gone and r4 stays where it was."""
    dt = 0.25
    shape = np.array([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    header = {
        "scenario": "hand_made_formation", "dt": dt,
        "robots": [{"id": f"r{i}", "proximity": 0.4, "comm_range": 3.0, "max_speed": 1.0,
                    "fov": None} for i in range(5)],
        "obstacles": [], "targets": [], "shape": shape.tolist(), "goal": [8.0, 6.0],
        "controller": {"network_epsilon": 0.1},
    }
    rng = np.random.default_rng(0)
    start = rng.uniform(-1.5, 1.5, (5, 2))
    with RunWriter(path, header) as w:
        for k in range(epochs):
            s = k / max(epochs - 1, 1)
            q = (1 - s) * start + s * (np.array([8.0, 6.0]) + 1.5 * shape)
            lost = lost_at is not None and k >= lost_at
            if lost:
                s0 = lost_at / max(epochs - 1, 1)
                q[4] = (1 - s0) * start[4] + s0 * (np.array([8.0, 6.0]) + 1.5 * shape[4])
            w.write_epoch({"k": k, "t": k * dt, "robots": np.column_stack([q, np.zeros(5)]),
                           "applied": ["command"] * 4 + ["lost" if lost else "command"],
                           "obstacles": [], "targets": [],
                           "lambda2": {"proximity": 4.2 - 0.1 * s, "network": 1.0 + s,
                                       "coverage": None},
                           "status": "optimal", "solve_ms": 3.0, "certified": True,
                           "terms": {"shape": (1 - s) ** 2, "goal": 10 * (1 - s)}})
    return path


def check_figures(paths: list[Path], run: Path) -> None:
    assert [p.name for p in paths] == [TRAJECTORIES_FILE, TIMESERIES_FILE]
    for p in paths:
        assert p.parent == run and p.is_file()
        width, height = png_size(p)
        assert 400 <= width <= 4000 and 300 <= height <= 4000
        assert 10_000 < p.stat().st_size < 5_000_000


@pytest.mark.parametrize("kwargs", [
    {},
    {"obstacles": False},
    {"targets": False},
    {"obstacles": False, "targets": False, "fov": False, "goal": True},
    {"epochs": 1},
])
def test_tracking_runs(tmp_path, kwargs):
    run = tracking_run(tmp_path / "run", **kwargs)
    check_figures(plot_run(run), run)


def test_formation_run_without_obstacles_or_targets(tmp_path):
    run = formation_run(tmp_path / "run")
    check_figures(plot_run(run), run)


def test_a_lost_robot_is_marked_where_it_was_lost(tmp_path):
    from matplotlib.figure import Figure

    from sdpteam.world.figures import _draw_trajectories
    from sdpteam.world.record import read_run
    run = formation_run(tmp_path / "run", lost_at=15)
    check_figures(plot_run(run), run)
    header, epochs = read_run(run)
    ax = Figure().add_subplot(1, 1, 1)
    _draw_trajectories(ax, header, epochs)
    crosses = [ln for ln in ax.lines if ln.get_marker() == "X"]
    assert len(crosses) == 1
    assert np.allclose(crosses[0].get_xydata()[0], epochs[15]["robots"][4][:2])
    assert any("lost" in t.get_text() for t in ax.get_legend().get_texts())


def test_run_without_diagnostics_or_epochs(tmp_path):
    run = tmp_path / "bare"
    header = {"dt": 0.1, "robots": [{"id": "r0", "proximity": 0.3, "comm_range": 2.0,
                                     "max_speed": 1.0, "fov": None}],
              "obstacles": [], "targets": [], "shape": None, "goal": None}
    with RunWriter(run, header) as w:
        w.write_epoch({"k": 0, "t": 0.0, "robots": [[0.0, 0.0, 0.0]], "obstacles": [],
                       "targets": [], "lambda2": {"proximity": None, "network": None,
                                                  "coverage": None},
                       "status": "optimal", "solve_ms": None})
    check_figures(plot_run(run), run)
    empty = tmp_path / "empty"
    RunWriter(empty, header).close()
    for p in plot_run(empty):
        assert png_size(p)[0] > 0


def test_the_progress_panel_marks_the_relaxed_modes_and_stalls(tmp_path):
    from matplotlib.figure import Figure

    from sdpteam.world.figures import _draw_timeseries
    from sdpteam.world.record import read_run
    run = tracking_run(tmp_path / "run", epochs=40, obstacles=False, targets=False, fov=False, goal=True)
    header, epochs = read_run(run)
    for k, e in enumerate(epochs):  # the coordinator's liveness records, as a run holds them
        e["progress"] = {"mode": "column" if 10 <= k < 20 else "formation",
                         "shrunk": 1.2 if 25 <= k < 28 else None, "stalled": k >= 35}
    fig = Figure()
    _draw_timeseries(fig, header, epochs)
    ax = next(a for a in fig.axes if a.get_ylabel().startswith("goal"))
    labels = ax.get_legend_handles_labels()[1]
    assert {"goal distance [m]", "column", "shrunk", "stalled"} <= set(labels)
    # the goal distance is recomputed from the recorded positions
    line = next(ln for ln in ax.lines if ln.get_label() == "goal distance [m]")
    q = np.array(epochs[0]["robots"])[:, :2]
    assert line.get_ydata()[0] == pytest.approx(np.linalg.norm(q.mean(axis=0) - [14.0, 0.0]))
    check_figures(plot_run(run), run)


def test_the_scale_panel_shows_alpha_its_caps_and_the_team_size_from_ground_truth(tmp_path):
    """A free scale gets its own panel (the paper's Fig. 2(c)-(d)): the controller's alpha,
    max_scale, the liveness cap where it shrinks the formation, and the team's size from the
    recorded positions, which the hand-made run squeezes to 0.6 of the shape in the gap."""
    from matplotlib.figure import Figure

    from sdpteam.world.figures import _draw_timeseries
    from sdpteam.world.record import read_run
    run = tracking_run(tmp_path / "run", epochs=90, obstacles=False, targets=False, fov=False, goal=True)
    header, epochs = read_run(run)
    header["controller"]["max_scale"] = 1.6
    corners = np.array(header["shape"])
    for k, e in enumerate(epochs):
        q = np.array(e["robots"])[:, :2]
        e["terms"]["scale"] = float(np.sqrt(((q - q.mean(axis=0)) ** 2).sum(axis=1).mean())
                                    / np.sqrt((corners ** 2).sum(axis=1).mean()))
        e["progress"] = {"mode": "formation", "shrunk": 0.8 if 60 <= k < 70 else None, "stalled": False}
    fig = Figure()
    _draw_timeseries(fig, header, epochs)
    ax = next(a for a in fig.axes if a.get_ylabel() == "formation\nscale")
    lines = {ln.get_label(): ln for ln in ax.lines}
    assert {"scale alpha", "team size / shape size (ground truth)", "max_scale 1.6",
            "shrunk to pass (liveness cap)"} <= set(lines)
    size = lines["team size / shape size (ground truth)"].get_ydata()
    assert size.max() == pytest.approx(1.0, abs=1e-3) and size.min() == pytest.approx(0.6, abs=0.02)
    assert np.allclose(size, lines["scale alpha"].get_ydata())
    terms = next(a for a in fig.axes if a.get_ylabel() == "objective\nterms")
    assert "scale" not in terms.get_legend_handles_labels()[1]  # a variable, not a cost


def test_a_large_team_is_drawn_readably():
    """From LARGE_TEAM robots on, the trajectory figure keeps only snapshots whose team has
    moved clear of the one before (first and last kept) and draws the links in range once,
    in the last snapshot: a 100-robot figure was one mesh of overlapping snapshots."""
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    from sdpteam.world.figures import LARGE_TEAM, _apart, _draw_trajectories
    n, K = LARGE_TEAM + 6, 60
    grid = np.array([[x, y] for x in range(6) for y in range(6)], float)[:n]  # a 6 m square team
    poses = np.zeros((K, n, 3))
    for k in range(K):
        poses[k, :, :2] = grid + [0.2 * k, 0.0]  # 11.8 m in all: room for two clear snapshots
    kept = _apart(poses, list(range(0, K, 7)) + [K - 1])
    assert kept[0] == 0 and kept[-1] == K - 1
    centres = [poses[k, :, 0].mean() for k in kept]
    assert all(b - a >= 5.0 for a, b in zip(centres, centres[1:])), kept
    header = {"dt": 0.1, "robots": [{"id": f"r{i}", "proximity": 0.3, "comm_range": 1.5, "fov": None}
                                    for i in range(n)], "obstacles": [], "targets": []}
    epochs = [{"k": k, "t": 0.1 * k, "robots": poses[k].tolist(), "obstacles": [], "targets": []}
              for k in range(K)]
    ax = Figure().add_subplot(1, 1, 1)
    _draw_trajectories(ax, header, epochs)
    links = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(links) == 1  # the last snapshot's links only
    assert np.allclose(np.asarray(links[0].get_segments())[:, :, 0].min(), poses[-1, :, 0].min())
