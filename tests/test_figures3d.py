"""The figures, the animation and the Foxglove scene of a 3-D run (header ``dim`` 3): a top
and a side view, each the planar drawing projected onto its two axes, with the radio links
decided by the 3-D distance; bodies in the scene at their heights."""

from __future__ import annotations

import json

import numpy as np
import pytest
from matplotlib.collections import LineCollection

from sdpteam import inprocess, scenario
from sdpteam.world.animate import animate_run, frame_epochs, frame_figure
from sdpteam.world.figures import (
    _snapshots,
    links_in_range,
    plot_run,
    run_arrays,
    timeseries_figure,
    trajectory_figure,
)
from sdpteam.world.record import RunWriter, read_run, shape_error
from sdpteam.world.recording import SCENE_TOPIC, layout, write_mcap
from tests.test_figures import check_figures, formation_run
from tests.test_recording import _messages

K = 12
DT = 0.2
COMM = 2.0
PROX = [0.3, 0.3, 0.4, 0.4]
OBSTACLE_PROX = [0.6, 0.5]
GOAL = [8.0, -19.0, 6.0]
#: per robot its offset from the team's centre (x, y) and its height at k = 0. r0 and r1
#: are 0.3 m apart in x-y but 3 m apart in z: out of range (2 m), as are r1-r3, r0-r3 and
#: r1-r2 (within range in x-y); r0-r2 (1.5 m) and r2-r3 (1.53 m) are in range.
OFFSETS = np.array([[0.0, 0.0, 1.0], [0.3, 0.0, 4.0], [0.0, 1.5, 1.0], [0.3, 1.5, 2.5]])
LINKED = {(0, 2), (2, 3)}
SHAPE = [[0.0, 0.0, 0.0], [1.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 1.0, 1.0]]


def positions(k: int) -> np.ndarray:
    """(4, 3) m: the team at epoch k, moving along x at y = -20 (far from every height, so
    that a view drawing y where it should draw z shows) and climbing 0.05 m an epoch."""
    return OFFSETS + [0.5 * k, -20.0, 0.05 * k]


def obstacles(k: int) -> list[list[float]]:
    return [[3.0, -18.0, 3.0], [2.0 + 0.1 * k, -22.0, 6.0 - 0.2 * k]]


def flight_run(path, epochs: int = K):
    header = {
        "scenario": "hand_made_flight", "dt": DT, "dim": 3,
        "robots": [{"id": f"r{i}", "proximity": PROX[i], "comm_range": COMM, "max_speed": 1.0,
                    "fov": None, "kinematics": "holonomic", "axle_offset": 0.0} for i in range(4)],
        "obstacles": [{"id": "still", "proximity": OBSTACLE_PROX[0]},
                      {"id": "dive", "proximity": OBSTACLE_PROX[1]}],
        "targets": [], "shape": SHAPE, "goal": GOAL,
        "controller": {"network_epsilon": 0.1},
    }
    with RunWriter(path, header) as w:
        for k in range(epochs):
            q = positions(k)
            w.write_epoch({"k": k, "t": k * DT, "robots": np.column_stack([q, np.full(4, 0.1 * k)]),
                           "obstacles": obstacles(k), "targets": [], "waypoint": GOAL,
                           "lambda2": {"proximity": 3.5, "network": 0.4, "coverage": None},
                           "status": "optimal", "certified": True, "solve_ms": 2.0,
                           "terms": {"shape": 0.1, "goal": 10.0 - k}})
    return path


@pytest.fixture
def run(tmp_path):
    d = flight_run(tmp_path / "run")
    header, epochs = read_run(d)
    return d, header, epochs


def _links(ax) -> list[LineCollection]:
    return [c for c in ax.collections if isinstance(c, LineCollection)]


def _segments(coll: LineCollection) -> set:
    """The segments of a collection as sets of rounded endpoints (direction ignored)."""
    return {frozenset(tuple(np.round(p, 9)) for p in seg) for seg in coll.get_segments()}


def _expected(q: np.ndarray, cols: list[int]) -> set:
    return {frozenset((tuple(np.round(q[a, cols], 9)), tuple(np.round(q[b, cols], 9)))) for a, b in LINKED}


def test_a_3d_run_gets_both_figures(run):
    d, _, _ = run
    check_figures(plot_run(d), d)


def test_run_arrays_carry_the_dimension(run):
    _, header, epochs = run
    a = run_arrays(header, epochs)
    assert a.dim == 3
    assert a.poses.shape == (K, 4, 4) and a.obstacles.shape == (K, 2, 3)
    assert np.allclose(a.poses[5, :, :3], positions(5)) and np.allclose(a.poses[5, :, -1], 0.5)
    assert run_arrays({"robots": []}, [{"robots": [[1.0, 2.0, 0.3]]}]).dim == 2  # absent: planar


def test_links_are_judged_by_the_distance_in_the_runs_space():
    q = np.column_stack([positions(0), np.zeros(4)])
    ok = np.ones(4, bool)
    comm = np.full(4, COMM)
    assert set(links_in_range(q, comm, ok, 3)) == LINKED
    assert len(links_in_range(q, comm, ok, 2)) == 6  # in x-y alone every pair is in range
    ok[2] = False
    assert links_in_range(q, comm, ok, 3) == []


def test_the_trajectory_figure_of_a_3d_run_has_a_top_and_a_side_view(run, tmp_path):
    _, header, epochs = run
    fig = trajectory_figure(header, epochs)
    top, side = fig.axes
    assert (top.get_xlabel(), top.get_ylabel()) == ("x [m]", "y [m]")
    assert (side.get_xlabel(), side.get_ylabel()) == ("x [m]", "z [m]")
    assert "top view" in top.get_title() and "side view" in side.get_title()
    assert "hand_made_flight" in fig.get_suptitle()
    assert top.get_legend() is not None and side.get_legend() is None
    # a planar run keeps its one panel
    header2, epochs2 = read_run(formation_run(tmp_path / "planar"))
    (ax,) = trajectory_figure(header2, epochs2).axes
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x [m]", "y [m]")
    assert "hand_made_formation" in ax.get_title()


def test_the_side_view_draws_the_heights(run):
    _, header, epochs = run
    fig = trajectory_figure(header, epochs)
    fig.canvas.draw()
    top, side = fig.axes
    poses = run_arrays(header, epochs).poses
    for i in range(4):  # the robot paths come first, one line each
        assert np.allclose(top.lines[i].get_xydata(), poses[:, i, [0, 1]])
        assert np.allclose(side.lines[i].get_xydata(), poses[:, i, [0, 2]])
    z = poses[:, :, 2]
    y0, y1 = side.get_ylim()
    assert y0 <= z.min() and z.max() <= y1
    assert side.dataLim.y0 <= z.min() and z.max() <= side.dataLim.y1
    assert y0 > -10.0  # the team's y (about -20) is not in the side view
    y0, y1 = top.get_ylim()
    assert y0 <= -20.0 and -18.5 <= y1 < 0.0  # nor its heights (1 m and up) in the top view
    # the moving obstacle's keep-out disc, at its height in the side view
    k_last = _snapshots(K)[-1]
    o = obstacles(k_last)[1]
    discs = [p for p in side.patches if np.allclose(p.center, (o[0], o[2]))]
    assert len(discs) == 1 and discs[0].radius == pytest.approx(OBSTACLE_PROX[1])


def test_a_snapshot_links_the_pairs_in_range_in_3d_only(run):
    _, header, epochs = run
    fig = trajectory_figure(header, epochs)
    snaps = _snapshots(K)
    for ax, cols in zip(fig.axes, ([0, 1], [0, 2])):
        links = _links(ax)
        assert len(links) == len(snaps)
        for coll, k in zip(links, snaps):
            assert _segments(coll) == _expected(positions(k), cols)


def test_the_progress_panel_measures_from_the_3d_centroid(run):
    _, header, epochs = run
    fig = timeseries_figure(header, epochs)
    ax = next(a for a in fig.axes if a.get_ylabel().startswith("goal"))
    line = next(ln for ln in ax.lines if ln.get_label() == "goal distance [m]")
    want = [np.linalg.norm(positions(k).mean(axis=0) - GOAL) for k in range(K)]
    assert np.allclose(line.get_ydata(), want)
    flat = np.linalg.norm(positions(0)[:, :2].mean(axis=0) - GOAL[:2])
    assert abs(line.get_ydata()[0] - flat) > 0.5  # the heights count
    err = next(ln for a in fig.axes for ln in a.lines if ln.get_label() == "shape error")
    assert err.get_ydata()[3] == pytest.approx(shape_error(positions(3), np.array(SHAPE)))


def _rotate_x(o: tuple[float, float, float, float]) -> np.ndarray:
    """The +x axis turned by the unit quaternion ``o`` = (x, y, z, w)."""
    x, y, z, w = o
    return np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])


def test_the_foxglove_scene_of_a_3d_run_places_bodies_at_their_heights(run):
    """The MCAP recording, read back with the MCAP library's protobuf decoder: robots and
    obstacles as spheres at their heights inside translucent tolerance spheres, the links
    in range in 3-D drawn between the robots' centres, the step arrows along the 3-D step,
    the waypoint at its height."""
    d, header, epochs = run
    msgs = _messages(write_mcap(d), SCENE_TOPIC)
    assert len(msgs) == K
    for k, (_, _, upd) in enumerate(msgs):
        ents = {e.id: e for e in upd.entities}
        q = positions(k)
        for i in range(4):
            ent = ents[f"robot/r{i}"]
            body, tol = ent.spheres
            for s in (body, tol):
                p = s.pose.position
                assert (p.x, p.y, p.z) == pytest.approx(tuple(q[i]))
            assert tol.size.x == pytest.approx(2 * PROX[i]) and tol.color.a < 1.0
            assert body.size.x < tol.size.x
            assert not ent.cylinders  # no flat discs in 3-D
            assert ent.texts[0].pose.position.z > q[i, 2]
            if k + 1 < K:
                arrow, step = ent.arrows[0], positions(k + 1)[i] - q[i]
                assert arrow.shaft_length + arrow.head_length == pytest.approx(np.linalg.norm(step))
                o = arrow.pose.orientation
                assert _rotate_x((o.x, o.y, o.z, o.w)) == pytest.approx(step / np.linalg.norm(step))
            else:
                assert not ent.arrows
        pts = [(p.x, p.y, p.z) for p in ents["links"].lines[0].points]
        got = {frozenset((tuple(np.round(a, 9)), tuple(np.round(b, 9)))) for a, b in zip(pts[::2], pts[1::2])}
        assert got == _expected(q, [0, 1, 2])
        for spec, o, prox in zip(header["obstacles"], obstacles(k), OBSTACLE_PROX):
            body, tol = ents[f"obstacle/{spec['id']}"].spheres
            assert (body.pose.position.z, tol.pose.position.z) == pytest.approx((o[2], o[2]))
            assert tol.size.z == pytest.approx(2 * prox)
        assert ents["waypoint"].spheres[0].pose.position.z == pytest.approx(GOAL[2])


@pytest.mark.parametrize("d", [(1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 0.0, 2.0), (0.0, 0.0, -1.0),
                               (0.3, -0.4, 1.2), (-2.0, 1.0, -0.5)])
def test_a_step_arrow_points_along_the_3d_step(d):
    from sdpteam.world.recording import _toward
    o = _toward(d)
    assert sum(c * c for c in o) == pytest.approx(1.0)
    assert _rotate_x(o) == pytest.approx(np.asarray(d) / np.linalg.norm(d))


def test_the_layout_of_a_3d_run_looks_obliquely_down(run):
    _, header, _ = run
    def camera(h):
        return json.loads(layout(h).to_json())["content"]["items"][0]["content"]["config"]["cameraState"]
    assert camera(header)["perspective"] is True and camera(header)["phi"] > 0
    assert camera({})["perspective"] is False and camera({})["phi"] == 0


def test_the_animation_of_a_3d_run_shows_both_views(run):
    from PIL import Image
    d, header, epochs = run
    gif = animate_run(d, max_frames=6)
    im = Image.open(gif)
    assert im.n_frames == len(frame_epochs(K, 6))
    frames = []
    for i in range(im.n_frames):
        im.seek(i)
        frames.append(np.asarray(im.convert("RGB"), dtype=int))
    assert all(np.abs(a - b).sum() > 0 for a, b in zip(frames, frames[1:]))  # the team moves
    k = 7
    fig = frame_figure(header, epochs, k)
    top, side = fig.axes
    assert (side.get_xlabel(), side.get_ylabel()) == ("x [m]", "z [m]")
    assert "top view" in top.get_title() and "side view" in side.get_title()
    z = positions(k)[:, 2]
    y0, y1 = side.get_ylim()
    assert y0 <= z.min() and z.max() <= y1 and y0 > -10.0
    for ax, cols in ((top, [0, 1]), (side, [0, 2])):
        (links,) = _links(ax)
        assert _segments(links) == _expected(positions(k), cols)
    (planar,) = frame_figure(*read_run(formation_run(d.parent / "planar")), 0).axes
    assert planar.get_ylabel() == "" and "hand_made_formation" in planar.get_title()


def test_a_recorded_flight_3d_run_gets_figures_and_an_animation(tmp_path):
    """The real record of the in-process 3-D team: poses (x, y, z, theta), no targets."""
    sc = scenario.load("flight_3d")
    d = tmp_path / "flight"
    with RunWriter(d, sc.header()) as w:
        for e in inprocess.run(sc, 8):
            w.write_epoch(e.record)
    header, epochs = read_run(d)
    assert header["dim"] == 3 and len(epochs[0]["robots"][0]) == 4
    check_figures(plot_run(d), d)
    _, side = trajectory_figure(header, epochs).axes
    z = np.array([e["robots"] for e in epochs])[:, :, 2]
    y0, y1 = side.get_ylim()
    assert y0 <= z.min() and z.max() <= y1
    assert animate_run(d, max_frames=3).stat().st_size > 1000
