"""Liveness (README, "Liveness"): the route around static obstacles, the shrunk formation
and the column through narrow passages, stall detection, and the run's outcome.

Closed-loop cases run the three pure cores (sdpteam.inprocess) in lockstep and with the
real-time latency allowance; safety is recomputed from the world's ground truth at every
substep (tests.test_dynamic_world.check), progress from the recorded positions with
geometry written here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sdpteam.coordinator.liveness import Liveness, LivenessParams, blocking_pairs, shape_residual
from sdpteam.coordinator.route import Route
from sdpteam import classes, inprocess, scenario
from sdpteam.errors import InvalidInput, ScenarioError
from sdpteam.world.core import WorldCore
from sdpteam.world.record import outcome
from sdpteam.coordinator import initial_state, validate

from .test_dynamic_world import MODES, check, load


def _clearance(points, centres, tol):
    """Ground truth, written here: each point's distance to the nearest obstacle centre
    minus that obstacle's tolerance."""
    d = np.linalg.norm(np.asarray(points)[:, None, :] - np.asarray(centres)[None], axis=2)
    return (d - np.asarray(tol)[None]).min(axis=1)


def _wall_with_gap(gap_centre_distance: float):
    """A wall across x = 5 from y = -6 to 6: obstacles of tolerance 0.3 m, 0.4 m apart, the
    two beside the opening at y = +-gap_centre_distance / 2."""
    half = np.arange(gap_centre_distance / 2, 6.0, 0.4)
    ys = np.concatenate([-half[::-1], half])
    return np.column_stack([np.full(len(ys), 5.0), ys]), np.full(len(ys), 0.3)


# ---------------------------------------------------------------------------- route

def test_the_route_goes_through_the_gap_and_keeps_clear_of_every_obstacle():
    centres, tol = _wall_with_gap(1.2)  # a 0.6 m clear opening at y = 0
    r = Route(centres, tol, (10.0, 0.0), [(0.0, 3.0)], footprint=0.5)
    path = r.path((0.0, 3.0))
    assert np.linalg.norm(path[-1] - [10.0, 0.0]) <= r.h
    assert (_clearance(path, centres, tol) > 0).all()
    crossing = path[np.argmin(np.abs(path[:, 0] - 5.0))]
    assert abs(crossing[1]) < 0.3  # through the opening, not round the wall's end at |y| = 6
    # the cost is a length: at least the straight distance, near the path's own length
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    assert np.hypot(10.0, 3.0) <= r.cost((0.0, 3.0)) <= (1 + 1.0) * length + r.h
    # the waypoint is seen in a straight line from the leader, and is on the way
    wp = r.waypoint((0.0, 3.0), 4.0)
    seg = np.linspace((0.0, 3.0), wp, 200)
    assert (_clearance(seg, centres, tol) > 0).all()
    assert r.cost(wp) < r.cost((0.0, 3.0)) - 1.0


def test_the_waypoint_cuts_no_corner_the_formation_would_sweep_into():
    """Round a wall's end the farthest point the leader sees lies past the corner, on a
    chord that grazes it (0.12 m here): with ``keep`` = the formation's radius the chord keeps
    that much clear, or as much as its two ends have, recomputed from the obstacles; and
    the waypoint still moves on along the route."""
    ys = np.arange(-6.0, 0.0 + 1e-9, 0.4)
    centres, tol = np.column_stack([np.full(len(ys), 5.0), ys]), np.full(len(ys), 0.3)
    r = Route(centres, tol, (10.0, -3.0), [(0.0, -3.0)], footprint=1.2)
    grazing = []
    for p in r.path((0.0, -3.0))[::4]:
        free = r.waypoint(p, 4.0)
        grazing.append(_clearance(np.linspace(p, free, 200), centres, tol).min())
        wp = r.waypoint(p, 4.0, keep=1.0)
        chord = _clearance(np.linspace(p, wp, 200), centres, tol).min()
        ends = _clearance(np.array([p, wp]), centres, tol)
        if not np.allclose(wp, r.goal):
            assert chord >= min(1.0, *ends) - 2 * r.h, (p, wp, chord)
            assert r.cost(wp) < r.cost(p) - r.h  # on along the route
    assert min(grazing) < 0.3  # without keep the chord grazes the corner


def test_a_waypoint_at_a_walls_end_is_moved_off_the_corner():
    """A shortest route hugs the end of a wall it turns round; a formation centred there
    straddles the wall. The leader's waypoint is moved straight away from the wall's end
    toward the formation's radius of clearance (recomputed here from the obstacles), and
    the leader still sees it in a straight line."""
    ys = np.arange(-6.0, 0.0 + 1e-9, 0.4)
    centres, tol = np.column_stack([np.full(len(ys), 5.0), ys]), np.full(len(ys), 0.3)
    # a narrow footprint, as when the route is planned for a formation smaller than the
    # one the team spreads to: the route keeps only that much from the wall
    r = Route(centres, tol, (10.0, -3.0), [(0.0, -3.0)], footprint=0.1)
    assert r.group_size == pytest.approx(np.full(len(ys), 6.0 + 0.6))  # one wall
    path = r.path((0.0, -3.0))
    corner = path[np.argmin(_clearance(path, centres, tol))]
    assert _clearance(corner[None], centres, tol)[0] < 0.2  # the route hugs the end
    moved = 0
    for p in path[::3]:
        for keep in (1.0, 1.5):
            hugging = r.waypoint(p, 4.0)  # keep = 0: a point of the route itself
            wp = r.waypoint(p, 4.0, keep=keep)
            if np.allclose(wp, r.goal):
                continue
            assert _clearance(np.linspace(p, wp, 200), centres, tol).min() > 0, (p, wp)
            c_wp = _clearance(wp[None], centres, tol)[0]
            if _clearance(hugging[None], centres, tol)[0] < 0.2:
                moved += c_wp >= 0.9 * keep
    assert moved >= 4


def test_a_relieved_waypoint_stays_ahead_of_the_leader_and_keeps_the_chords_margin():
    """Out of a cup and round its rim the route turns by half a turn: straight off the
    rim's end points back the way the leader came (60 of 212 waypoints went backward so). The relieved waypoint is still ahead of
    the leader on the route, and its chord keeps what the chord rule asked of the route
    point it replaced (recomputed here from the obstacles)."""
    x0, half, depth = 8.0, 2.5, 3.0
    wall = [(x0, y) for y in np.arange(-half, half + 1e-9, 0.4)]
    for side in (-1, 1):
        wall += [(x, side * half) for x in np.arange(x0 - 0.4, x0 - depth - 1e-9, -0.4)]
    centres, tol = np.array(wall), np.full(len(wall), 0.3)
    r = Route(centres, tol, (18.0, 0.0), [(6.0, 0.0)], footprint=0.1)

    class Unrelieved(Route):
        def relieved(self, p, w, keep, margin=0.0):
            return np.asarray(w, float)
    r0 = Unrelieved(centres, tol, (18.0, 0.0), [(6.0, 0.0)], footprint=0.1)
    checked = 0
    for p in r.path((6.0, 0.0)):
        for keep in (1.0, 1.5, 2.0):
            wp, w0 = r.waypoint(p, 4.0, keep=keep), r0.waypoint(p, 4.0, keep=keep)
            if np.allclose(wp, r.goal):
                continue
            assert r.cost(wp) < r.cost(p), (p, keep, wp)
            # the chord rule's margin for the route point (route.waypoint), where it held
            need = min(keep, *_clearance(np.array([p, w0]), centres, tol)) - r.h
            if need > 0 and _clearance(np.linspace(p, w0, 300), centres, tol).min() >= need:
                chord = _clearance(np.linspace(p, wp, 300), centres, tol).min()
                assert chord >= need - r.h, (p, keep, wp, chord, need)
                checked += 1
    assert checked >= 20


def test_a_waypoint_stays_in_a_gap_and_beside_an_obstacle_smaller_than_the_formation():
    """The relief moves a waypoint only off a wall: in a gap the clearance grows across it in
    neither direction, and a lone pillar smaller than the formation is one the team flows
    round (shrinking, like the paper's), so those points stay where they are."""
    centres, tol = _wall_with_gap(1.0)  # a 0.4 m opening at y = 0
    r = Route(centres, tol, (10.0, 0.0), [(0.0, 2.0)], footprint=0.5)
    in_gap = np.array([5.0, 0.0])
    assert np.allclose(r.relieved((3.0, 0.0), in_gap, 2.0), in_gap)
    beside_wall = np.array([4.5, 3.0])  # 0.2 m clear of the wall, 3 m off the opening
    moved = r.relieved((2.0, 3.0), beside_wall, 1.5)
    assert moved[0] < beside_wall[0] - 1.0 and _clearance(moved[None], centres, tol)[0] >= 1.4
    pillar = Route(np.array([[5.0, 0.0]]), np.array([0.9]), (10.0, 0.0), [(0.0, 0.0)])
    assert pillar.group_size == pytest.approx([1.8])
    near = np.array([5.0, 1.0])
    assert np.allclose(pillar.relieved((2.0, 1.0), near, 1.5), near)  # 1.8 m < 2 x 1.5 m
    assert not np.allclose(pillar.relieved((2.0, 1.0), near, 0.8), near)  # a pillar wider than it


def test_the_waypoint_is_the_goal_when_the_straight_line_is_clear():
    centres, tol = _wall_with_gap(1.2)
    r = Route(centres, tol, (10.0, 0.0), [(0.0, 0.0)])
    assert np.allclose(r.waypoint((7.0, 2.0), 4.0), (10.0, 0.0))
    assert not np.allclose(r.waypoint((0.0, 3.0), 4.0), (10.0, 0.0))


def test_width_ahead_measures_the_opening():
    for centre_distance in (1.0, 1.6, 2.4):
        centres, tol = _wall_with_gap(centre_distance)
        r = Route(centres, tol, (10.0, 0.0), [(0.0, 0.0)], resolution=0.05)
        # half the clear stretch for robot centres: centre_distance / 2 - tolerance
        want = centre_distance / 2 - 0.3
        assert r.width_ahead((0.0, 0.0), 12.0) == pytest.approx(want, abs=0.08), centre_distance
        assert r.width_ahead((0.0, 0.0), 2.0) > 2.0  # the wall is farther than 2 m ahead


def test_a_goal_inside_a_closed_ring_is_unreachable():
    a = np.linspace(0, 2 * math.pi, 40, endpoint=False)
    centres = np.column_stack([10 + 2.5 * np.cos(a), 2.5 * np.sin(a)])
    r = Route(centres, np.full(40, 0.3), (10.0, 0.0), [(0.0, 0.0)])
    assert not r.reachable((0.0, 0.0)) and math.isinf(r.cost((0.0, 0.0)))
    assert r.reachable((10.5, 0.5))


# ---------------------------------------------------------------------------- stalls

def _liveness(text: str, **params) -> tuple[Liveness, scenario.Scenario]:
    sc = scenario.loads(text)
    return Liveness(sc, LivenessParams(**params)), sc


def test_a_team_that_does_not_move_is_stalled_after_stall_time_and_not_before():
    lv, sc = _liveness(classes.gap(width=1.0), stall_time=2.0, min_progress=0.25)
    q = initial_state(sc).positions
    ids = sc.robot_ids
    recs = [lv.observe(0.1 * k, ids, q) for k in range(31)]
    stalled = [k for k, r in enumerate(recs) if r["stalled"]]
    assert stalled and stalled[0] == 20  # 2.0 s after the first observation
    assert recs[20]["since"] == 0.0 and not recs[19]["stalled"]
    assert all(recs[k]["stalled"] for k in range(20, 31))  # it stays stalled


def test_a_team_that_moves_toward_the_goal_is_not_stalled():
    lv, sc = _liveness(classes.gap(width=1.0), stall_time=2.0)
    q = initial_state(sc).positions
    recs = [lv.observe(0.1 * k, sc.robot_ids, q + [0.05 * k, 0.0]) for k in range(60)]
    assert not any(r["stalled"] for r in recs)


def test_a_team_at_its_goal_in_shape_is_reached_not_stalled():
    lv, sc = _liveness(classes.gap(width=1.0), stall_time=1.0)
    q = np.array(sc.shape) + np.array(sc.goal.waypoint)
    recs = [lv.observe(0.1 * k, sc.robot_ids, q) for k in range(30)]
    assert all(r["reached"] and not r["stalled"] for r in recs)
    # at the goal but out of shape: not reached
    bent = q.copy()
    bent[0] += [0.0, 0.8]
    assert not lv.observe(3.0, sc.robot_ids, bent)["reached"]


@pytest.mark.parametrize("late_every, cause", [(None, "blocked"), (1, "late commands"), (3, "blocked")])
def test_the_world_puts_a_stall_down_to_late_commands_only_when_most_windows_were_late(late_every, cause):
    """From the ground truth: a team that stands still while its commands arrive late is a
    timing stall (with the late fraction and the measured latency in words), not a
    blocked way; a few late windows do not make it one."""
    from sdpteam.world.record import _progress, stall_detail
    sc = scenario.loads(classes.gap(width=1.0))
    header = sc.header()
    q = initial_state(sc).positions
    ids = list(sc.robot_ids)
    epochs = [{"t": 0.1 * k, "robots": q.tolist(), "commanded": ids,
               "late": ids if late_every and k % late_every == 0 else []} for k in range(80)]
    reached, stalled = _progress(header, epochs, 14.0, 0.0)
    assert reached is False and stalled["since"] == 0.0 and stalled["cause"] == cause
    assert stalled["late_fraction"] == pytest.approx(0.0 if not late_every else 1.0 / late_every, abs=0.01)
    text = stall_detail({"stalled": stalled, "latency_s": {"allowance": 0.05, "p90": 0.061}})
    assert text.startswith("stalled since t=0.0 s")
    assert ("100% of the windows since late: command latency p90 61 ms against an allowance of 50 ms"
            in text) == (cause == "late commands")


def test_progress_in_shape_alone_counts():
    lv, sc = _liveness(classes.gap(width=1.0), stall_time=1.0, min_progress=0.1)
    goal = np.array(sc.goal.waypoint) + [3.0, 0.0]  # the leader stays 3 m off the goal
    shape = np.array(sc.shape)
    bent = shape.copy()
    bent[:, 1] *= 3.0
    recs = []
    for k in range(40):  # the formation straightens out over 4 s, the leader does not move
        f = k / 39
        recs.append(lv.observe(0.1 * k, sc.robot_ids, goal + (1 - f) * bent + f * shape))
    assert not any(r["stalled"] for r in recs[:35])


def test_blocking_pairs_name_the_pairs_at_their_tolerance():
    from sdpteam.coordinator.certificates import TeamArrays
    from sdpteam.coordinator.model import Obstacles, RobotSpec
    robots = [RobotSpec(f"r{i}", 1.0, 0.3, 3.0) for i in range(3)]
    q = np.array([[0.0, 0.0], [0.35, 0.0], [5.0, 0.0]])
    obs = Obstacles(("w1", "w2"), [[5.0, 0.4], [9.0, 9.0]], proximity=[0.3, 0.3])
    got = blocking_pairs(("r0", "r1", "r2"), q, obs, TeamArrays(robots))
    assert [g["pair"] for g in got] == ["r0-r1", "r2-w1"]
    assert got[0]["slack"] == pytest.approx(0.05) and got[1]["slack"] == pytest.approx(0.1)


def test_shape_residual_is_zero_for_a_similar_configuration():
    s = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    rot = np.array([[0.6, -0.8], [0.8, 0.6]])
    assert shape_residual(3 * s @ rot.T + [4.0, -1.0], s) < 1e-12
    assert shape_residual(s[[1, 0, 2]], s) > 0.3


@pytest.mark.parametrize("field, value, message", [
    ("stall_time", 0, "stall_time"), ("min_progress", -1, "min_progress"),
    ("relax", "column", "relax"), ("route", "yes", "route"), ("lookahead", math.inf, "lookahead"),
])
def test_bad_liveness_settings_are_refused_with_their_name(field, value, message):
    with pytest.raises(InvalidInput, match=message):
        LivenessParams(**{field: value})
    text = classes.gap() + f"\n[liveness]\n{field} = {value!r}\n".replace("'", '"').replace("inf", "inf")
    with pytest.raises(ScenarioError, match=rf"\[liveness\].*{message}"):
        scenario.loads(text)


def test_an_unknown_liveness_key_is_refused():
    with pytest.raises(ScenarioError, match=r"\[liveness\]: unknown key\(s\) stall"):
        scenario.loads(classes.gap() + "\n[liveness]\nstall = 3.0\n")


# ---------------------------------------------------------------------------- closed loop

def _truth_progress(sc, logs):
    """(goal distance of the centroid, shape error) at the last epoch, from ground truth."""
    q = np.array(logs[-1].record["robots"])[:, :2]
    return (float(np.linalg.norm(q.mean(axis=0) - np.array(sc.goal.waypoint))),
            shape_residual(q, np.array(sc.shape)))


def _summary(sc, logs):
    core = WorldCore(sc)
    core.epochs = [e.record for e in logs]
    core.contacts = sum(e.record["contacts"] for e in logs)
    return core.summary()


def _reaches(sc):
    """Runs ``sc`` closed loop and asserts, from ground truth at every substep, no pair
    inside its tolerance and every epoch certified, and the goal reached in shape (from
    the recorded positions and as the world's outcome); returns the logs."""
    logs = inprocess.run(sc, keep_substeps=True)
    check(sc, logs, min_certified=1.0)
    dist, err = _truth_progress(sc, logs)
    assert dist <= sc.goal_tolerance and err <= 0.1, (dist, err)
    s = _summary(sc, logs)
    assert s["outcome"] == "reached" and s["stalled"] is None
    return logs


@pytest.mark.parametrize("mode", sorted(MODES))
@pytest.mark.parametrize("text", [
    pytest.param(classes.gap(seed=0, width=0.2), id="gap-single-file"),
    pytest.param(classes.gap(seed=3, rows=3, cols=2, width=0.25), id="gap-3x2"),
    pytest.param(classes.gap(seed=600, width=0.8), id="gap-two-abreast"),
    pytest.param(classes.cup(seed=0), id="cup"),
    pytest.param(classes.cup(seed=2, n=5, depth=4.0), id="cup-deep"),
    # the leader's chord cut the cup's rim and its lower row ended inside the cup, held
    # there by the network LMI (stalled 8.2 m short before the waypoint cut no corner)
    pytest.param(classes.cup(seed=607, n=6, depth=4.0, opening=5.0), id="cup-deep-rim"),
])
def test_the_team_reaches_its_goal_past_walls_and_cups(mode, text):
    sc = load(text, MODES[mode])
    _reaches(sc)


@pytest.mark.parametrize("mode", sorted(MODES))
@pytest.mark.parametrize("args", [dict(seed=0), dict(seed=2, per_row=3), dict(seed=3, per_row=5),
                                  dict(seed=4, gap=2.0)], ids=["4x2", "3x2", "5x2", "4x2-close"])
def test_two_rows_swap_places_head_on(mode, args):
    sc = load(classes.head_on(**args), MODES[mode])
    logs = inprocess.run(sc, keep_substeps=True)
    check(sc, logs, min_certified=1.0)
    q = np.array(logs[-1].record["robots"])[:, :2]
    assert shape_residual(q, np.array(sc.shape)) <= 0.1
    # every robot is in the other row now, on the far side of the start's centre line
    start = initial_state(sc).positions
    centre = start[:, 1].mean()
    assert ((q[:, 1] - centre) * (start[:, 1] - centre) < 0).all()
    modes = [e.record["progress"]["mode"] for e in logs]
    assert "lanes" in modes and modes[-1] == "formation"
    assert _summary(sc, logs)["outcome"] == "reached"


def test_without_relaxation_the_rows_knot_and_the_stall_is_reported():
    sc = load(classes.head_on(seed=0) + '\n[liveness]\nrelax = "none"\n')
    logs = inprocess.run(sc)
    s = _summary(sc, logs)
    assert s["outcome"] == "stalled" and s["shape_error"] > 0.5
    stalled = [e for e in logs if e.record["progress"]["stalled"]]
    assert stalled and any("-" in b["pair"] and b["pair"].count("r") == 2
                           for b in stalled[0].record["progress"]["blocking"])  # robot-robot


@pytest.mark.parametrize("mode", sorted(MODES))
def test_a_wide_block_rounds_a_walls_end_without_straddling_it(mode, monkeypatch):
    """gap(seed=605, width=0.1) at 5 Hz: the 0.1 m opening is too narrow for the route's
    grid, so the route goes round the wall's end, hugging it. Over zenoh in real time the
    leader headed for the end itself, the block straddled the wall, and the robots on the
    wrong side were dragged up along it by their links: stalled 5 m short, every epoch
    certified. With the waypoint moved off the corner it is reached; without, it stalls."""
    text = (classes.gap(seed=605, rows=2, cols=3, width=0.1, epochs=150)
            .replace("dt = 0.1", "dt = 0.2"))
    sc = load(text, MODES[mode])
    _reaches(sc)
    if mode == "lockstep":  # the control, once: the suite's time
        monkeypatch.setattr(Route, "relieved", lambda self, p, w, keep, margin=0.0: np.asarray(w, float))
        logs = inprocess.run(sc)
        assert _summary(sc, logs)["outcome"] == "stalled"


@pytest.mark.parametrize("mode", sorted(MODES))
@pytest.mark.parametrize("text", [
    pytest.param(classes.corridor(seed=1), id="corridor"),
    pytest.param(classes.ring_swap(seed=0), id="ring-8"),
    pytest.param(classes.ring_swap(seed=1, n=10, radius=3.5), id="ring-10"),
])
def test_a_corridor_and_a_ring_swap_reach_their_goals(mode, text):
    """Two classes written after the layer (2026-12-24), and passed by it unchanged: a block
    enters a 6 m corridor 0.5 m wide through a wall in single file; robots on a circle
    each drive to the point opposite, all their ways crossing at the centre."""
    sc = load(text, MODES[mode])
    _reaches(sc)


def test_a_corridor_the_proximity_certificate_crowds_shut_is_stalled_and_says_why():
    """0.2 m clear in a corridor of obstacles 0.4 m apart: inside it a robot is within
    0.15 m of four obstacles at once. lambda2 >= N - 1 bounds the sum of a robot's deficits
    (DESIGN.md 1.3), and at proximity_gain 10 four such deficits exceed it, so no step in is
    certified: the run is stalled, the proximity certificate named, and the advice given.
    At proximity_gain 20 the same robot goes through."""
    from sdpteam.world.record import stall_detail
    text = classes.corridor(seed=6, rows=1, cols=1, width=0.2, length=4.0, epochs=150)
    sc = load(text)
    logs = inprocess.run(sc)
    s = _summary(sc, logs)
    assert s["outcome"] == "stalled" and "proximity" in s["stalled"]["tight"], s["stalled"]
    assert "proximity certificate tight" in stall_detail(s) and "proximity_gain" in stall_detail(s)
    assert s["certified_fraction"] == 1.0 and s["collisions"] == 0
    sharper = load(text.replace("proximity_gain = 10.0", "proximity_gain = 20.0"))
    _reaches(sharper)


def test_the_column_is_used_only_through_the_gap_and_the_shape_restored():
    sc = load(classes.gap(seed=1, width=0.2))
    logs = inprocess.run(sc)
    modes = [e.record["progress"]["mode"] for e in logs]
    assert "column" in modes
    first, last = modes.index("column"), len(modes) - 1 - modes[::-1].index("column")
    x = [np.mean(np.array(e.record["robots"])[:, 0]) for e in logs]
    wall = 6.0
    assert x[first] < wall < x[last] + 1.0  # switched before the wall, kept until through
    assert modes[-1] == "formation"


def test_a_truly_blocked_team_is_reported_stalled_with_the_blocking_pairs():
    sc = load(classes.enclosed(seed=0))
    logs = inprocess.run(sc, keep_substeps=True)
    check(sc, logs, min_certified=1.0)
    stall_time = sc.liveness_params().stall_time
    first = next(e for e in logs if e.record["progress"]["stalled"])
    # the team stopped at the ring: reported within stall_time of its last progress
    assert first.record["t"] - first.record["progress"]["since"] <= stall_time + sc.dt + 1e-9
    blocking = first.record["progress"]["blocking"]
    assert blocking and all(b["slack"] <= 0.15 for b in blocking)
    ring = {o.id for o in sc.obstacles}
    assert any(b["pair"].split("-")[1] in ring for b in blocking)
    s = _summary(sc, logs)
    assert s["outcome"] == "stalled" and not s["reached"]
    assert s["stalled"]["since"] <= first.record["progress"]["since"] + 1.0
    assert s["stalled"]["blocking"]


def test_outcomes_tell_reached_stalled_unsafe_and_unfinished_apart():
    assert outcome({"collisions": 1, "reached": True}) == "unsafe"
    assert outcome({"collisions": 0, "wrong_certificates": 1, "reached": True}) == "unsafe"
    assert outcome({"collisions": 0, "reached": True, "stalled": None}) == "reached"
    assert outcome({"collisions": 0, "reached": False, "stalled": {"since": 3.0}}) == "stalled"
    assert outcome({"collisions": 0, "reached": False, "stalled": None}) == "unfinished"
    assert outcome({"collisions": 0, "reached": None, "coverage_fraction": 0.97}) == "reached"
    assert outcome({"collisions": 0, "reached": None, "coverage_fraction": 0.5}) == "unfinished"


def test_without_the_route_the_cup_stalls_and_says_so():
    """The route is what gets the team out: with it off the same cup is a stall (and the
    report names it), which is also what the issue saw before the route existed."""
    sc = load(classes.cup(seed=0) + "\n[liveness]\nroute = false\n")
    logs = inprocess.run(sc)
    s = _summary(sc, logs)
    assert s["outcome"] == "stalled", s["outcome"]
    assert any(e.record["progress"]["stalled"] for e in logs)


# ---------------------------------------------------------------------------- over zenoh

@pytest.mark.integration
def test_over_zenoh_in_real_time_a_gap_in_single_file_is_passed(tmp_path):
    """The whole team as processes over zenoh (`sdpteam run`), in real time: the block goes
    through the single-file gap, and the ground truth says so."""
    from .test_realtime import run
    path = tmp_path / "gap.toml"
    # epochs of 0.2 s (5 Hz), the allowance 0.15 s: the test is about the liveness of the
    # passage, not about the machine's speed. At 10 Hz with 0.08 s a fast phase of this VM
    # passed (command latency median 23 ms alone); in a slow one (median 78-97 ms) the
    # coordinator missed most ticks (319 of 450 epochs without a decision on CI) and the
    # team stood in the gap: a timing stall (reported as one), not what this test is about
    path.write_text(classes.gap(seed=0, width=0.2, mode="realtime", epochs=225)
                    .replace("dt = 0.1", "dt = 0.2")
                    .replace('mode = "realtime"', 'mode = "realtime"\nlatency = 0.15'))
    sc = scenario.load(str(path))
    assert sc.latency == 0.15 and sc.dt == 0.2
    err, header, recs, summary = run(path, tmp_path / "run")
    lat = summary["latency_s"]
    print(f"gap in real time: command latency median {1e3 * lat['median']:.0f} ms (allowance "
          f"{1e3 * lat['allowance']:.0f} ms), {100 * summary['late_fraction']:.1f} % of the windows late, "
          f"{summary['statuses'].get('no_diagnostics', 0)} epochs without a decision")
    assert summary["outcome"] == "reached" and "sdpteam run: reached: " in err, (summary["stalled"], err[-2000:])
    assert summary["collisions"] == 0
    q = np.array(recs[-1]["robots"])[:, :2]
    assert np.linalg.norm(q.mean(axis=0) - np.array(sc.goal.waypoint)) <= sc.goal_tolerance
    assert any(r["progress"]["mode"] == "column" for r in recs if r.get("progress"))
    centres = np.array([o.position for o in sc.obstacles])
    for r in recs:  # every robot clear of every wall obstacle, recomputed
        q = np.array(r["robots"])[:, :2]
        assert (_clearance(q, centres, np.full(len(centres), 0.3)) >= -1e-9).all(), r["k"]


@pytest.mark.integration
def test_over_zenoh_in_real_time_a_deep_cup_is_walked_round(tmp_path):
    """A 4 m deep cup across the way, in real time over zenoh (at 5 Hz, the allowance
    declared above this machine's latency under load, as for the gap): reached round the cup from the
    ground truth, no robot ever inside a wall obstacle's tolerance."""
    from .test_realtime import run
    path = tmp_path / "cup.toml"
    # 5 Hz and a 0.15 s allowance, as for the gap
    path.write_text(classes.cup(seed=607, n=6, depth=4.0, opening=5.0, mode="realtime", epochs=150)
                    .replace("dt = 0.1", "dt = 0.2")
                    .replace('mode = "realtime"', 'mode = "realtime"\nlatency = 0.15'))
    sc = scenario.load(str(path))
    assert sc.latency == 0.15 and sc.dt == 0.2
    err, header, recs, summary = run(path, tmp_path / "run")
    assert summary["outcome"] == "reached", (summary["stalled"], err[-2000:])
    assert summary["collisions"] == 0
    print(f"cup in real time: {100 * summary['late_fraction']:.1f} % of the windows late")
    q = np.array(recs[-1]["robots"])[:, :2]
    assert np.linalg.norm(q.mean(axis=0) - np.array(sc.goal.waypoint)) <= sc.goal_tolerance
    centres = np.array([o.position for o in sc.obstacles])
    for r in recs:
        q = np.array(r["robots"])[:, :2]
        assert (_clearance(q, centres, np.full(len(centres), 0.3)) >= -1e-9).all(), r["k"]


@pytest.mark.integration
def test_over_zenoh_a_blocked_team_ends_stalled_with_its_exit_code(tmp_path):
    from sdpteam.protocol import OUTCOMES

    from .test_realtime import run
    path = tmp_path / "enclosed.toml"
    path.write_text(classes.enclosed(seed=1, epochs=150))
    err, header, recs, summary = run(path, tmp_path / "run")
    assert summary["outcome"] == "stalled" and OUTCOMES["stalled"] == 5
    assert "sdpteam run: stalled (stalled since t=" in err and "blocking r" in err
    assert summary["stalled"]["blocking"] and summary["collisions"] == 0


def test_the_formation_shrinks_to_pass_and_recovers_like_the_papers_fig_2():
    """paper_formation: the delta's scale alpha drops well below its cap while the team
    passes the obstacles and comes back near it at the goal (Fig. 2(c)-(d)), every epoch
    certified, the goal reached in shape."""
    sc = scenario.load("paper_formation")
    assert validate(sc).ok
    logs = inprocess.run(sc, keep_substeps=True)
    check(sc, logs, min_certified=1.0)
    cap = sc.controller_params().max_scale
    alpha = np.array([e.record["terms"]["scale"] for e in logs])
    low = int(np.argmin(alpha))
    assert alpha.max() >= 0.85 * cap and alpha[low] <= 0.6 * cap, (alpha.max(), alpha[low])
    assert 0.2 * len(logs) < low < 0.9 * len(logs)  # in the passage, not at the start or end
    assert alpha[-10:].min() >= 0.85 * cap  # recovered
    dist, err = _truth_progress(sc, logs)
    assert dist <= sc.goal_tolerance and err <= 0.1


# ---------------------------------------------------------------------------- targets

def _coverage(sc, logs):
    from sdpteam.world.record import targets_covered
    fovs = [{"range": r.fov.range, "theta_min": r.fov.theta_min, "theta_max": r.fov.theta_max}
            for r in sc.robots]
    return np.array([targets_covered(np.array(e.record["robots"]), fovs, np.array(e.record["targets"]))
                     for e in logs])


@pytest.mark.parametrize("mode", sorted(MODES))
@pytest.mark.parametrize("args", [dict(seed=2, legs=4, speed=1.45), dict(seed=0, speed=1.45),
                                  dict(seed=5, speed=1.3, legs=4), dict(seed=0, legs=4, speed=1.45),
                                  dict(seed=10, legs=4, speed=1.45)],
                         ids=["1.45-4legs", "1.45", "1.3", "1.45-past-a-robot", "1.45-seed10"])
def test_a_target_faster_than_the_robots_that_turns_and_stops_stays_covered(mode, args):
    """Seeds 0 and 10 with four legs were lost for 5-6 s without the aiming rows
    (coverage 0.86-0.89): the target ran past the one robot covering it (0.3 m off) while
    the others, 3-5 m away, were not turning toward it (coordinator.aim). Without the
    near rows (a robot so close that the target's reach disc fills 3/4 of its cone backs
    off) seed 10 had 7 % of its epochs uncertified; with them each case here had >= 98.5 %,
    and since re-acquisition takes a certified step where one is found (its own, or the
    search's with its turn), every epoch is certified."""
    sc = load(classes.track(**args), MODES[mode])
    logs = inprocess.run(sc, keep_substeps=True)
    check(sc, logs, min_certified=1.0)
    covered = _coverage(sc, logs)
    assert covered.mean() >= 0.95 and covered[-20:].all(), covered.mean()
    s = _summary(sc, logs)
    assert s["outcome"] == "reached" and s["coverage_fraction"] == pytest.approx(covered.mean())
    # every uncertified step is a re-acquiring one, failing only the coverage certificate
    for e in logs:
        if not e.record["certified"] and e.result is not None and e.result.status == "uncertified_step":
            assert e.result.message.startswith("re-acquiring") and set(e.result.failed) <= {"coverage"}


@pytest.mark.parametrize("seed, speed, mode", [(10, 1.45, "latency"), (10, 1.5, "latency")])
def test_a_re_acquisition_turns_the_search_toward_the_targets(seed, speed, mode):
    """A re-acquisition step that fails coverage alone is not taken at once: the bounded
    search runs first with the re-acquisition's turn (the search alone never turns a
    robot), and its certified step is taken ('escape'). On track(legs=4, speed=1.45), seed
    4 in lockstep had 4 epochs uncertified before the search (196 of 200; 4,000 random
    steps and turns found certified ones at each) and seed 0 with the latency model 3.
    Since the aiming rows see the bearing move with the robot (coordinator.aim), those
    runs no longer lose the target, and in lockstep no seed of 0-59 meets the case; seed
    10 with the latency model does, at 1.45 and 1.5 m/s: every epoch is certified, 0
    contacts, the target covered throughout."""
    sc = load(classes.track(seed=seed, legs=4, speed=speed), MODES[mode])
    logs = inprocess.run(sc, keep_substeps=True)
    check(sc, logs, min_certified=1.0)
    assert _coverage(sc, logs).all()
    searched = [e for e in logs if e.result.message == "re-acquiring: no program's step keeps "
                "the targets covered; a searched step does"]
    assert searched
    for e in searched:
        kinds = [a.kind for a in e.result.attempts]
        assert kinds[-2:] == ["reacquire", "search"] and e.result.attempts[-1].solver_status == "found"
        assert e.result.status == "escape" and e.result.certified
        assert "coverage" in e.result.attempts[-2].failed


@pytest.mark.parametrize("seed, mode", [(10, "latency"), (59, "lockstep")])
def test_a_certified_re_acquiring_step_is_taken(seed, mode):
    """When every rung of the ladder is infeasible and holding is not certified, the program
    with a soft coverage LMI re-acquires the target; where its step passes every exact
    check it is taken at once ('escape', 're-acquiring'), not passed over for a safety
    program that does not look at the targets. Measured on track(seed=10, legs=4,
    speed=1.45) with the 50 ms latency model: the safety program's step taken at epoch 59
    left no certified step in the six epochs after it (4,000 random steps checked at each);
    taking this one, the run is certified throughout, and over seeds 0-11 2,397 of 2,400
    epochs were certified instead of 2,391. Seed 59 in lockstep meets the case too (seed
    0 did, until the aiming rows saw the bearing move with the robot)."""
    sc = load(classes.track(seed=seed, legs=4, speed=1.45), MODES[mode])
    logs = inprocess.run(sc, keep_substeps=True)
    check(sc, logs, min_certified=1.0)
    taken = 0
    for e in logs:
        kinds = [a.kind for a in e.result.attempts]
        if "reacquire" in kinds and not e.result.attempts[kinds.index("reacquire")].failed:
            assert kinds[-1] == "reacquire" and e.result.status == "escape" and e.result.certified
            assert e.result.message.startswith("re-acquiring")
            taken += 1
    assert taken  # the case arose


@pytest.mark.parametrize("args", [dict(seed=0, speed=1.45, turn=0.025), dict(seed=4, speed=3.0)],
                         ids=["slow-turning-robots", "3-m-per-s"])
def test_a_lost_target_is_re_acquired_and_the_loss_reported(args):
    """Robots that turn at the paper's 0.025 rad/s, or a target at three times their speed:
    coverage is lost while the target runs; the team moves to regain it instead of holding,
    and does. (With the aiming rows a target at 1.8 or 2.2 m/s is never lost.)"""
    sc = load(classes.track(**args))
    logs = inprocess.run(sc, keep_substeps=True)
    check(sc, logs, min_certified=0.5)
    covered = _coverage(sc, logs)
    assert not covered.all() and covered[-40:].all()  # lost, then regained for good
    lost = [e for e in logs if e.record["progress"]["coverage_lost_since"] is not None]
    assert lost and all(e.result.status != "uncertified_hold" for e in lost)
    assert any(e.result.message.startswith("re-acquiring") for e in lost)
    s = _summary(sc, logs)
    spans = s["coverage_lost"]["spans"]
    assert spans and s["coverage_lost"]["total_s"] == pytest.approx((~covered).sum() * sc.dt)
    assert spans[-1][1] <= logs[-40].record["t"] + 1e-9


def test_a_target_out_of_sensing_range_is_followed_to_its_predicted_place():
    from sdpteam.coordinator.model import Targets
    lv, sc = _liveness(classes.track(seed=0))
    seen = Targets(("t0",), [[1.0, 2.0]], [[1.0, 0.0]], max_speed=[1.5])
    assert np.allclose(lv.follow(0.0, seen), [1.0 + sc.dt, 2.0])  # the sensed prediction
    gone = Targets()
    assert np.allclose(lv.follow(1.0, gone), [1.0 + 1.0 + sc.dt, 2.0])  # from the last sighting
    assert np.allclose(lv.follow(60.0, gone), [1.0 + 3.0, 2.0])  # at most PREDICT_S ahead
    lv2, _ = _liveness(classes.track(seed=0))
    assert lv2.follow(0.0, gone) is None  # never seen: the controller's goal


def test_a_robot_left_behind_a_wall_is_led_along_its_own_route():
    """Five robots past a wall, one behind it: its straight way to its place crosses the
    wall, so it is a straggler: the formation is held at its scale and its place moved, the
    others' places keep the shape."""
    from sdpteam.coordinator.model import Obstacles
    lv, sc = _liveness(classes.gap(seed=0, width=0.8))
    wall = np.array([o.position for o in sc.obstacles])
    opening_y = wall[np.argmax(np.diff(wall[:, 1])), 1] + 0.5 * np.diff(wall[:, 1]).max()
    q = np.array(sc.shape) + [9.0, 0.0]
    q[3] = [wall[0, 0] - 0.6, opening_y - 2.0]  # behind the wall, 2 m beside the opening
    plan = lv.plan(sc.robot_ids, q, Obstacles())
    assert lv.stragglers == (sc.robot_ids[3],)
    shape, theta, cap, floor = plan.formation
    assert cap == floor  # the scale is held
    others = [i for i in range(len(q)) if i != 3]
    s0 = np.array(sc.shape)[others]
    assert shape_residual(shape[others], s0) < 1e-9  # the others keep the shape
    assert shape_residual(shape, np.array(sc.shape)) > 0.05  # the straggler's place moved
    # nobody behind a wall: no straggler, no override
    lv2, _ = _liveness(classes.gap(seed=0, width=0.8))
    assert lv2.plan(sc.robot_ids, np.array(sc.shape) + [9.0, 0.0], Obstacles()).formation is None
    assert lv2.stragglers == ()


def test_robots_left_behind_whose_routes_end_at_one_point_keep_distinct_places(monkeypatch):
    """Two stragglers within a metre of the same point of their routes (here every route's
    visible point is made that one point) used to be given that point as their place: the
    formation had two coinciding points and the coordinator refused it (seen with 100
    robots: 'shape: points 47 and 58 coincide'). Their places now stay apart by more than
    the tolerance, and the formation is valid."""
    from sdpteam.coordinator.model import Obstacles
    from sdpteam.coordinator.route import Route
    from sdpteam.coordinator.shape import validate_shape
    lv, sc = _liveness(classes.gap(seed=0, width=0.8))
    wall = np.array([o.position for o in sc.obstacles])
    q = np.array(sc.shape) + [9.0, 0.0]
    q[3] = [wall[0, 0] - 0.6, 0.0]
    q[4] = [wall[0, 0] - 0.6, -0.7]
    point = np.array([wall[0, 0] - 0.2, -0.35])  # within a metre of both
    monkeypatch.setattr(Route, "waypoint", lambda self, p, lookahead, margin=0.0, keep=0.0: point.copy())
    plan = lv.plan(sc.robot_ids, q, Obstacles())
    assert set(lv.stragglers) == {sc.robot_ids[3], sc.robot_ids[4]}
    shape, theta, cap, floor = plan.formation
    validate_shape(shape, len(q))
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    places = shape @ rot.T * cap
    assert np.linalg.norm(places[3] - places[4]) >= 0.3 + 0.2 - 1e-9


def test_an_invalid_liveness_formation_never_stops_the_team(monkeypatch):
    """The coordinator uses the scenario's shape when the layer's formation is refused."""
    from sdpteam.coordinator.core import CoordinatorCore
    from sdpteam.coordinator.liveness import Plan
    sc = load(classes.gap(seed=0, width=1.0))
    team = inprocess.Team(sc)
    bad = np.zeros((len(sc.robots), 2))  # every point the same: refused by validate_shape
    monkeypatch.setattr(team.coordinator.liveness, "plan",
                        lambda *a, **k: Plan(None, (bad, 0.0), "column"))
    e = team.epoch(0)
    assert isinstance(team.coordinator, CoordinatorCore)
    assert e.record["status"] == "optimal" and e.record["certified"]


@pytest.mark.integration
def test_over_zenoh_in_real_time_rows_swap_head_on(tmp_path):
    from .test_realtime import check_ground_truth, run
    path = tmp_path / "head_on.toml"
    path.write_text(classes.head_on(seed=7, per_row=4, mode="realtime", epochs=120))
    sc = scenario.load(str(path))
    err, header, recs, summary = run(path, tmp_path / "run")
    assert check_ground_truth(header, recs, summary) >= 0.95
    assert summary["outcome"] == "reached" and summary["shape_error"] <= 0.1
    assert any(r["progress"]["mode"] == "lanes" for r in recs if r.get("progress"))
    start, q = initial_state(sc).positions, np.array(recs[-1]["robots"])[:, :2]
    centre = start[:, 1].mean()
    assert ((q[:, 1] - centre) * (start[:, 1] - centre) < 0).all()  # every robot crossed


@pytest.mark.integration
def test_over_zenoh_in_real_time_a_fast_target_stays_covered(tmp_path):
    from .test_realtime import check_ground_truth, run
    path = tmp_path / "track.toml"
    # real time: the latency allowance is dt / 2 = 0.1 s (the in-process cases use 0.05 s);
    # without the aiming rows this instance was covered 94.7 % of the time at 1.45 m/s
    path.write_text(classes.track(seed=2, legs=4, speed=1.45, mode="realtime", epochs=150))
    err, header, recs, summary = run(path, tmp_path / "run")
    print(f"track 1.45 m/s over zenoh: coverage {summary['coverage_fraction']:.3f}, certified "
          f"{summary['certified_fraction']:.3f} (not: {summary['uncertified']}), late windows "
          f"{summary.get('late_fraction')}")
    # certified 0.83-0.92 in three runs before 2026-12-24's re-acquisition changes, 0.96 and
    # 1.0 after (the rest re-acquiring: a target that outruns the cones cannot be certified
    # covered for every motion within its bound); coverage 1.0
    assert check_ground_truth(header, recs, summary) >= 0.75
    # what was not certified was the coverage, or a late command: never a collision certificate
    assert set(summary["uncertified"]) <= {"coverage", "execution"}, summary["uncertified"]
    assert summary["coverage_fraction"] >= 0.95 and summary["outcome"] == "reached"
    assert summary["coverage_lost"] is not None


@pytest.mark.parametrize("summary, code, text", [
    ({"outcome": "reached"}, 0, "reached"),
    ({"outcome": "unfinished"}, 4, "unfinished"),
    ({"outcome": "stalled", "stalled": {"since": 7.0, "blocking": [{"pair": "r1-o3", "slack": 0.01}]}},
     5, "stalled since t=7.0 s, blocking r1-o3"),
    ({"outcome": "stalled", "stalled": {"since": 2.5, "cause": "late commands", "late_fraction": 0.9},
      "latency_s": {"allowance": 0.05, "p90": 0.07}}, 5,
     "stalled since t=2.5 s, 90% of the windows since late: command latency p90 70 ms against an "
     "allowance of 50 ms; raise [world] latency"),
    ({"outcome": "unsafe", "collisions": 3, "wrong_certificates": 0}, 6, "unsafe: 3 FCL contact(s)"),
])
def test_sdpteam_check_tells_a_runs_outcome_by_its_exit_code(tmp_path, capsys, summary, code, text):
    import json

    from sdpteam.cli import main
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    assert main(["check", str(tmp_path)]) == code
    assert text in capsys.readouterr().out


@pytest.mark.parametrize("content, message", [
    (None, "no run summary"), ("{not json", "not a run summary"), ('{"outcome": "won"}', "not a run summary"),
])
def test_sdpteam_check_names_a_directory_that_is_no_run(tmp_path, capsys, content, message):
    from sdpteam.cli import main
    if content is not None:
        (tmp_path / "summary.json").write_text(content)
    assert main(["check", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err


def test_the_vectorized_route_queries_agree_with_the_single_ones():
    centres, tol = _wall_with_gap(1.2)
    r = Route(centres, tol, (10.0, 0.0), [(0.0, 0.0)])
    rng = np.random.default_rng(3)
    pts = rng.uniform([-3.0, -5.0], [12.0, 5.0], (200, 2))
    costs = r.costs(pts)
    for p, c in zip(pts, costs):
        if np.isfinite(c):  # on a free cell: the same as the single query
            assert c == pytest.approx(r.cost(p))
        else:
            assert not r.free[r._cell(p)]
    ends = rng.uniform([-3.0, -5.0], [12.0, 5.0], (200, 2))
    assert (r.visible_each(pts, ends) == np.array([r.visible(a, b) for a, b in zip(pts, ends)])).mean() > 0.97
