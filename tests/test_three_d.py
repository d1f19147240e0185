"""3-D teams (docs/three-d.md): the scenario, the certificates with 3-D distances, the world,
the agent and the coordinator's checks of dimension, and the bundled flight_3d closed loop,
judged from the world's ground truth. The shape operator's kernels: tests/test_shape3d.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sdpteam import inprocess, scenario
from sdpteam.agents.core import AgentCore
from sdpteam.coordinator import initial_state, make_controller, validate
from sdpteam.coordinator.certificates import TeamArrays, swept_certificates
from sdpteam.coordinator.controller import Controller
from sdpteam.coordinator.core import CoordinatorCore, Reported
from sdpteam.coordinator.graphs import network_graph, proximity_deficits
from sdpteam.coordinator.model import ControllerParams, Goal, Obstacles, RobotSpec, TeamState
from sdpteam.coordinator.reach import min_norm_minus_linear, obstacle_clearance
from sdpteam.coordinator.separation import separation
from sdpteam.errors import InvalidInput, ScenarioError
from sdpteam.world.core import WorldCore
from sdpteam.world.record import summarize
from sdpteam.world.sim import Window, World

FLIGHT = scenario.resolve("flight_3d").read_text()

SMALL = """
[scenario]
name = "small3d"
dt = 0.1
epochs = 60
[world]
mode = "lockstep"
floor = 0.0
[goal]
waypoint = [3.0, 0.0, 2.0]
[robot_defaults]
max_speed = 1.0
proximity = 0.3
comm_range = 3.0
sensing_radius = 6.0
[[robots]]
id = "a"
position = [0.0, 0.0, 1.0]
[[robots]]
id = "b"
position = [0.0, 0.0, 2.0]
"""


def _with(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


# ---------------------------------------------------------------------------- scenario

def test_a_3d_scenario_loads_with_its_dimension_and_planar_layers_off():
    sc = scenario.loads(FLIGHT)
    assert sc.dim == 3 and all(len(r.position) == 3 for r in sc.robots)
    assert all(len(o.position) == 3 and len(o.velocity) == 3 for o in sc.obstacles)
    assert len(sc.shape[0]) == 3 and len(sc.goal.waypoint) == 3
    assert sc.header()["dim"] == 3
    live = sc.liveness_params()  # the route and the relaxation are planar: off
    assert live.route is False and live.relax == "none"
    assert scenario.load("paper_formation").dim == 2
    assert scenario.load("paper_formation").liveness_params().route is True


@pytest.mark.parametrize("old, new, match", [
    # a robot of the other dimension is named
    ('position = [-1.0, 0.0, 1.0]', 'position = [-1.0, 0.0]', r"robots\[1\] \(a1\)\.position: 2 coordinates"),
    ('position = [4.5, -2.0, 1.6]', 'position = [4.5, -2.0]', r"obstacles\[0\] \(low\)\.position: expected \[x, y, z\]"),
    ('velocity = [0.0, 0.9, 0.0]', 'velocity = [0.0, 0.9]', r"obstacles\[3\] \(cross\)\.velocity"),
    ('[0.0, 0.0, 0.0], [-1.0, 0.8, 0.0]', '[0.0, 0.0], [-1.0, 0.8, 0.0]', r"\[shape\]\.points\[0\]"),
    ('waypoint = [14.0, -6.0, 4.5]', 'waypoint = [14.0, -6.0]', r"\[goal\]\.waypoint"),
    ('position = [0.0, 0.0, 1.0]', 'position = [0.0, 0.0, 1.0]\nfov = {range = 4.0, theta_min = -0.5, theta_max = 0.5, phi_min = 0.3, phi_max = -0.3}',
     r"a0.*fov: need -pi/2 <= phi_min < phi_max <= pi/2"),
    ('position = [0.0, 0.0, 1.0]', 'position = [0.0, 0.0, 1.0]\nkinematics = "unicycle"\naxle_offset = 0.1\nmax_turn_rate = 2.0',
     r"a0.*unicycle drives on the ground"),
    ('[world]', '[liveness]\nroute = true\n[world]', r"\[liveness\]\.route"),
    ('[world]', '[liveness]\nrelax = "shape"\n[world]', r"\[liveness\]\.relax"),
    ('[world]', '[[targets]]\nid = "t0"\nposition = [1.0, 1.0]\n[world]', r"targets\[0\] \(t0\)\.position: expected \[x, y, z\]"),
    ('[world]', '[[targets]]\nid = "t0"\nposition = [1.0, 1.0, 1.0]\n[world]', r"targets need robots with a fov"),
])
def test_a_3d_scenario_refuses_what_does_not_fit_naming_it(old, new, match):
    with pytest.raises(ScenarioError, match=match):
        scenario.loads(_with(FLIGHT, old, new))


def test_a_planar_scenario_refuses_a_3d_point_and_an_elevation_band():
    text = scenario.resolve("paper_formation").read_text()
    with pytest.raises(ScenarioError, match=r"obstacles\[0\] \(s0\)\.position: expected \[x, y\]"):
        scenario.loads(_with(text, "position = [4.0, -2.2]", "position = [4.0, -2.2, 1.0]"))
    track = scenario.resolve("paper_tracking").read_text()
    assert "theta_max" in track
    with pytest.raises(ScenarioError, match=r"phi_min and phi_max \(the elevation band\) are for a 3-D"):
        scenario.loads(track.replace("theta_max =", "phi_min = -0.5, theta_max =", 1))


# ---------------------------------------------------------------------------- reach, graphs, rows

def test_the_closed_form_window_minimum_in_3d_matches_a_dense_search():
    rng = np.random.default_rng(3)
    k = 200
    a, b = rng.normal(size=(k, 3)) * 2, rng.normal(size=(k, 3))
    c = rng.uniform(0, 1.5, k)
    got = min_norm_minus_linear(a, b, c, 0.0, 1.0)
    u = np.linspace(0, 1, 20001)
    dense = (np.linalg.norm(a[:, None] + u[None, :, None] * b[:, None], axis=2) - c[:, None] * u).min(axis=1)
    assert (got <= dense + 1e-9).all()  # the closed form is the minimum: never above a sample
    assert np.abs(got - dense).max() < 1e-6
    # the planar rows give the planar formula's values (the third coordinate 0)
    flat = min_norm_minus_linear(a[:, :2], b[:, :2], c, 0.0, 1.0)
    a0, b0 = a.copy(), b.copy()
    a0[:, 2] = b0[:, 2] = 0.0
    assert np.allclose(flat, min_norm_minus_linear(a0, b0, c, 0.0, 1.0), atol=1e-12)


def test_the_obstacle_clearance_in_3d_bounds_every_sampled_motion_within_the_bounds():
    """Robots on straight 3-D segments against obstacles moving any way within max_speed
    and max_accel (constant accelerations that keep within max_speed): the clearance bound
    is never above a sampled motion's distance minus the tolerance, and is tight for some."""
    rng = np.random.default_rng(11)
    k, lead, dt = 300, 0.05, 0.1
    start = rng.normal(size=(k, 3)) * 1.5
    step = rng.normal(size=(k, 3)) * 0.1
    pos = rng.normal(size=(k, 3)) * 1.5
    vel = rng.normal(size=(k, 3)) * 0.4
    vmax = np.linalg.norm(vel, axis=1) + rng.uniform(0, 0.5, k)
    amax = rng.uniform(0, 3.0, k)
    radius, tol = rng.uniform(0, 0.1, k), np.full(k, 0.3)
    bound = obstacle_clearance(start, step, lead, dt, pos, vel, vmax, amax, radius, tol)
    t = np.linspace(lead, lead + dt, 61)  # the window the bound covers
    worst_gap = np.inf
    for _ in range(40):
        acc = rng.normal(size=(k, 3))
        acc *= (amax * rng.uniform(0, 1, k) / np.linalg.norm(acc, axis=1))[:, None]
        body = pos[:, None] + vel[:, None] * t[None, :, None] + 0.5 * acc[:, None] * t[None, :, None] ** 2
        speed = np.linalg.norm(vel[:, None] + acc[:, None] * t[None, :, None], axis=2)
        ok = (speed <= vmax[:, None] + 1e-12).all(axis=1)
        off = rng.normal(size=(k, 3))  # anywhere within the initial uncertainty
        off *= (radius * rng.uniform(0, 1, k) / np.linalg.norm(off, axis=1))[:, None]
        u = (t - lead) / dt
        robot = start[:, None] + u[None, :, None] * step[:, None]
        d = (np.linalg.norm(robot - body - off[:, None], axis=2) - tol[:, None]).min(axis=1)
        assert (bound[ok] <= d[ok] + 1e-9).all()
        worst_gap = min(worst_gap, float(np.median(d[ok] - bound[ok])))
    assert worst_gap < 0.5  # the bound is not vacuous: it tracks the motions it covers


@pytest.mark.parametrize("graph", ["proximity", "network"])
def test_3d_graph_gradients_are_the_true_derivatives(graph):
    rng = np.random.default_rng(5)
    n = 5
    q = rng.uniform(-1.2, 1.2, (n, 3))
    obs = rng.uniform(-1.5, 1.5, (2, 3))
    prox = np.full(n, 0.3)

    def build(points):
        if graph == "proximity":
            return proximity_deficits(points, prox, obs, np.full(2, 0.4), 4.0, 3 * n)
        return network_graph(points, np.full(n, 2.5), 3.0, 0.5, 3 * n)
    g = build(q)
    assert g.dim == 3 and not g.headings and g.jacobian.shape == (len(g.weight), 3 * n)
    x = rng.normal(size=3 * n) * 1e-6
    fd = build(q + x.reshape(n, 3)).weight - g.weight
    assert np.allclose(g.jacobian @ x, fd, rtol=1e-4, atol=1e-12)
    assert np.abs(fd).max() > 1e-9  # the weights do move with the step


def test_3d_separation_rows_imply_the_swept_clearance():
    """Every step within the speed limits that satisfies the half-space rows passes the swept
    clearance check, for robots and obstacles at different heights."""
    rng = np.random.default_rng(2)
    n, m, dt, lead = 6, 3, 0.1, 0.05
    specs = [RobotSpec(f"r{i}", 1.0, 0.3, 3.0) for i in range(n)]
    team = TeamArrays(tuple(specs))
    # robots on two layers 0.42 m apart, within a step of their tolerance; obstacles between
    start = np.array([[0, 0, 0], [0.42, 0, 0], [0, 0.42, 0], [0, 0, 0.42], [0.42, 0, 0.42],
                      [0, 0.42, 0.42]], float) + rng.normal(size=(n, 3)) * 0.01
    obs = Obstacles(("o0", "o1", "o2"), [[0.42, 0.45, 0.0], [0.45, 0.42, 0.45], [-0.4, 0.2, 0.25]],
                    rng.normal(size=(m, 3)) * 0.2, [0.3] * m, max_accel=[0.0, 2.0, np.inf])
    # a floor just below the lower layer: its robots are within a step of it
    floor = float(start[:3, 2].min()) - 0.15 - 0.05
    team = TeamArrays(tuple(specs), floor)
    sep = separation(team.ids, team.proximity, start, team.max_speed * dt, obs, lead, dt, 3 * n,
                     floor=floor)
    assert len(sep) and sep.G.shape[1] == 3 * n and not sep.inside
    assert {lab for lab in sep.labels if lab.endswith("-floor")} == {"r0-floor", "r1-floor", "r2-floor"}
    assert sep.floor.sum() == 3 and not sep.floor[sep.margin_rows(True)].any()
    kept = low = 0
    for _ in range(3000):
        dq = rng.normal(size=(n, 3))
        dq *= (rng.uniform(0, 1, n) * dt / np.linalg.norm(dq, axis=1))[:, None]
        if (sep.G @ dq.ravel() >= sep.h).all():
            kept += 1
            c = swept_certificates(team, start, start + dq, obs, lead, dt)["clearance"]
            assert c.value >= -1e-6
        elif (team.floor_margin(start + dq) < 0).any():
            low += 1  # a step into the floor is never among those the rows allow
    assert kept >= 5 and low > 0


# ---------------------------------------------------------------------------- controller

def _pair(z_gap: float, **kw):
    specs = [RobotSpec("a", 1.0, 0.3, 3.0), RobotSpec("b", 1.0, 0.3, 3.0)]
    return Controller(specs, None, ControllerParams(), 0.1, dim=3, **kw)


def test_robots_stacked_above_each_other_are_apart_in_3d():
    """Two robots at the same x-y, 0.8 m apart in height: apart in 3-D (in the plane they
    would coincide), so the configuration is valid and a step is certified."""
    ctrl = _pair(0.8, goal=Goal(np.array([1.0, 0.0, 1.4])))
    state = TeamState(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.8]]))
    assert ctrl.validate(state).ok
    res = ctrl.step(state)
    assert res.certified and res.positions.shape == (2, 3)
    assert np.linalg.norm(res.positions[0] - res.positions[1]) >= 0.3
    close = TeamState(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.2]]))  # 0.2 m apart vertically
    report = ctrl.validate(close)
    assert not report.ok and any(v.subject == "a-b" for v in report.violations)


def test_a_3d_controller_refuses_input_of_the_other_dimension_naming_it():
    ctrl = _pair(1.0)
    with pytest.raises(InvalidInput, match="state.positions: 2 coordinates per robot, the team is 3-D"):
        ctrl.step(TeamState(np.zeros((2, 2))))
    state = TeamState(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    with pytest.raises(InvalidInput, match="obstacles.positions: 2 coordinates per obstacle"):
        ctrl.step(state, Obstacles(("o",), [[3.0, 0.0]], proximity=[0.3]))
    with pytest.raises(InvalidInput, match="goal.waypoint: 2 coordinates, the team is 3-D"):
        _pair(1.0, goal=Goal(np.array([1.0, 0.0])))
    with pytest.raises(InvalidInput, match="dim must be 2 or 3"):
        Controller([RobotSpec("a", 1.0, 0.3, 3.0)], None, ControllerParams(), 0.1, dim=4)
    from sdpteam.coordinator.model import FieldOfView, Targets
    with pytest.raises(InvalidInput, match="phi_min < phi_max"):
        FieldOfView(3.0, -0.5, 0.5, 0.4, 0.2)
    seeing = Controller([RobotSpec("a", 1.0, 0.3, 3.0, fov=FieldOfView(3.0, -0.5, 0.5))], None,
                        ControllerParams(), 0.1, dim=3)
    with pytest.raises(InvalidInput, match="targets.positions: 2 coordinates per target"):
        seeing.step(TeamState(np.zeros((1, 3)), headings=np.zeros(1)), None, Targets(("t",), [[1.0, 0.0]]))


@pytest.mark.parametrize("accel", ["0.0", "2.0", "inf"])
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_an_obstacle_dropping_onto_hovering_robots_is_escaped_above_the_floor(mode, accel):
    """Two robots hold at their goal, one above the other; an obstacle falls onto them from
    straight above at 0.8 m/s, declaring it may accelerate at up to ``accel`` (inf: it may
    turn at once, so its reach is a ball growing at its speed). They cannot outrun it
    downward: the floor is 1 m below. They must leave sideways (a planar controller would
    not see it coming), every epoch certified, and the ground truth keeps them apart from it
    and above the floor. (With no acceleration bound the rows along the line of centres
    pushed the lower robot straight down onto the floor, and the safety program then traded
    the floor against the mover: 608 contacts, the robots 2.9 m under ground.)"""
    text = _with(SMALL, 'waypoint = [3.0, 0.0, 2.0]', 'waypoint = [0.0, 0.0, 1.5]')
    text += f"""
[[obstacles]]
id = "drop"
position = [0.0, 0.0, 5.5]
motion = "constant"
velocity = [0.0, 0.0, -0.8]
max_accel = {accel}
proximity = 0.5
"""
    sc = scenario.loads(_with(text, 'mode = "lockstep"', f'mode = "{mode}"'))
    logs = inprocess.run(sc, 100)
    assert all(e.record["certified"] for e in logs)
    q = np.array([e.record["robots"] for e in logs])[:, :, :3]
    o = np.array([e.record["obstacles"] for e in logs])[:, 0, :3]
    gap = (np.linalg.norm(q - o[:, None], axis=2) - 0.5).min()
    assert gap >= 0 and sum(e.record["contacts"] for e in logs) == 0
    assert (q[:, :, 2] >= 0.15 - 1e-6).all()  # above the floor plus p / 2, all along
    # it fell past the robots' heights and into the floor's level: they stepped aside
    assert o[-1, 2] < q[:, :, 2].min() and np.linalg.norm(q[-1, :, :2], axis=1).max() > 0.5
    if mode == "lockstep" and accel == "0.0":  # without the floor the team flees down, through it
        free = scenario.loads(_with(text, "floor = 0.0\n", ""))
        z = np.array([e.record["robots"] for e in inprocess.run(free, 100)])[:, :, 2]
        assert z.min() < 0.0


def test_a_robot_inside_its_floor_tolerance_rises_even_under_a_mover():
    """A robot found below floor + p/2 (pushed there: no plan puts it there) is recovered
    upward, by as much as it must within nine tenths of its step, a mover above it or not."""
    specs = [RobotSpec("a", 1.0, 0.3, 3.0)]
    ctrl = Controller(specs, None, ControllerParams(), 0.1, dim=3, floor=0.0)
    for obstacles in (None, Obstacles(("o",), [[0.0, 0.0, 1.2]], [[0.0, 0.0, -0.5]], [0.5],
                                      max_accel=[np.inf])):
        res = ctrl.step(TeamState(np.array([[0.0, 0.0, 0.05]])), obstacles)
        assert res.status == "recovering" and any(lab == "a-floor" for lab, _ in res.inside)
        assert res.positions[0, 2] >= 0.05 + 0.09 - 1e-6, res.positions


def test_the_floor_is_validated_and_audited():
    sc = scenario.loads(SMALL)
    with pytest.raises(ScenarioError, match=r"\[goal\]\.waypoint: z = 0.1 m is below the floor"):
        scenario.loads(_with(SMALL, "waypoint = [3.0, 0.0, 2.0]", "waypoint = [3.0, 0.0, 0.1]"))
    assert sc.world.floor == 0.0 and sc.header()["floor"] == 0.0
    with pytest.raises(ScenarioError, match=r"robot a starts at z = 0.1 m, below the floor 0 m"):
        scenario.loads(_with(SMALL, "position = [0.0, 0.0, 1.0]", "position = [0.0, 0.0, 0.1]"))
    planar = scenario.resolve("paper_formation").read_text()
    with pytest.raises(ScenarioError, match=r"\[world\]\.floor: a floor is for a 3-D team"):
        scenario.loads(_with(planar, 'mode = "lockstep"', 'mode = "lockstep"\nfloor = 0.0'))
    # the controller names a robot below it
    ctrl = make_controller(sc)
    low = TeamState(np.array([[0.0, 0.0, 0.1], [0.0, 0.0, 2.0]]))
    report = ctrl.validate(low)
    assert [v.subject for v in report.violations if v.kind == "floor"] == ["a"]
    # the audit counts a body in the ground, and nothing above it
    from sdpteam.world.audit import CollisionAuditor
    aud = CollisionAuditor(["a", "b"], [0.3, 0.3], floor=0.0)
    res = aud.audit(np.array([[0.0, 0.0, 0.1], [3.0, 0.0, 0.16]]))
    assert [(c.a, c.b) for c in res.contacts] == [("a", "floor")]
    assert math.isclose(res.min_margin, 0.1 - 0.15)
    assert not aud.audit(np.array([[0.0, 0.0, 0.2], [3.0, 0.0, 0.16]])).contacts


# ---------------------------------------------------------------------------- world, agent, coordinator

def test_the_world_moves_senses_and_clips_in_3d():
    sc = scenario.loads(SMALL + """
[[obstacles]]
id = "o"
position = [2.0, 0.0, 4.0]
proximity = 0.3
""")
    w = World(sc)
    assert w.poses.shape == (2, 4) and w.dim == 3
    # a command above max_speed is clipped by its 3-D norm
    win = w.schedule(0, Window(0, 0.0, 0.1, (0.0, 0.6, 0.8 * 2), 0.0, "command"))
    assert win.reason == "limit" and math.isclose(np.linalg.norm(win.velocity), 1.0)
    w.advance(0.1)
    assert np.allclose(w.positions[0], [0.0, 0.1 * 0.6 / math.hypot(0.6, 1.6), 1.0 + 0.1 * 1.6 / math.hypot(0.6, 1.6)])
    # a huge (finite) velocity is clipped along its direction, not lost to an overflow
    big = w.schedule(1, Window(1, 0.1, 0.2, (1e200, 0.0, 1e200), 0.0, "command"))
    assert np.allclose(big.velocity, [math.sqrt(0.5), 0.0, math.sqrt(0.5)])
    obs, _ = w.sense(1)
    assert obs and np.allclose(obs[0].position, np.array([2.0, 0.0, 4.0]) - w.positions[1])
    with pytest.raises(InvalidInput, match="robot a: a velocity of 2 components for a 3-D world"):
        w.schedule(0, Window(1, 0.1, 0.2, (0.1, 0.0), 0.0, "command"))
    core = WorldCore(sc)
    assert core.schedule("a", 0, (0.5, 0.0), 0.0, "command", (0.0, 0.1), 0.0) is None
    assert core.refused["a"] == 1 and not core.world.drives[0]


def test_a_3d_agent_refuses_a_planar_command_and_holds_in_3d():
    a = AgentCore("a", 1.0, math.inf, watchdog=0.5, dim=3)
    a.on_observation(0.0, 0.0, 0)
    verdict, applied = a.on_command("a", 0, 1, (0.5, 0.0), 0.0, 0.0, (0.0, 0.1), 0.0)
    assert verdict == "invalid" and applied is None
    verdict, applied = a.on_command("a", 0, 2, (0.0, 0.0, 2.0), 0.0, 0.0, (0.0, 0.1), 0.0)
    assert verdict == "accepted" and applied.reason == "limit" and applied.velocity == (0.0, 0.0, 1.0)
    stop = a.watchdog_stop(10.0)
    assert stop.velocity == (0.0, 0.0, 0.0)


def test_the_coordinator_drops_a_report_of_the_other_dimension_and_keeps_the_robot():
    """Before and after a good report: the report is dropped ('dimension'), the robot is not
    lost for it, and its last good report stays; a planar team alike."""
    sc = scenario.loads(SMALL)
    core = CoordinatorCore(sc)
    flat = Reported("a", 1, 0, 0.0, (0.0, 0.0, 0.0), (), (), -1, (0.0, 0.0))
    assert core.offer(flat) == "dimension" and "a" not in core.reports
    assert "3-D team" in core.implausible
    good = Reported("a", 2, 0, 0.0, (0.0, 0.0, 1.0, 0.0), (), (), -1, (0.0, 0.0, 0.0))
    assert core.offer(good) is None
    again = Reported("a", 3, 0, 0.0, (0.0, 0.0, 0.0), (), (), -1, (0.0, 0.0))
    assert core.offer(again) == "dimension" and core.reports["a"] == good and not core.lost
    planar = CoordinatorCore(scenario.load("paper_formation"))
    assert planar.offer(Reported("r0", 1, 0, 0.0, (0.0, 0.0, 0.0), (), (), -1, (0.0, 0.0))) is None
    assert planar.offer(Reported("r0", 2, 0, 0.0, (0.0, 0.0, 1.0, 0.0), (), (), -1, (0.0, 0.0, 0.0))) == "dimension"
    assert not planar.lost


def test_the_summary_measures_3d_distances_and_connectivity():
    """Two robots 0.05 m apart in x-y but 2 m apart in height: the summary's separation is
    the 3-D distance, and with radio range 1.5 m the team is not connected."""
    header = {"dim": 3, "dt": 0.1, "robots": [{"id": "a", "comm_range": 1.5, "proximity": 0.3},
                                              {"id": "b", "comm_range": 1.5, "proximity": 0.3}],
              "obstacles": [{"id": "o", "proximity": 0.3}], "goal": [0.0, 0.0, 1.0]}
    epochs = [{"k": 0, "t": 0.0, "robots": [[0.0, 0.0, 0.0, 0.0], [0.05, 0.0, 2.0, 0.0]],
               "obstacles": [[0.0, 0.0, 3.0]], "targets": [], "status": "optimal", "certified": True}]
    s = summarize(header, epochs, 0, {})
    assert math.isclose(s["min_separation"]["robot_robot"], math.hypot(0.05, 2.0))
    assert math.isclose(s["min_separation"]["robot_obstacle"], math.hypot(0.05, 1.0))
    assert s["range_connected_fraction"] == 0.0
    assert math.isclose(s["goal_error"], math.hypot(0.025, 0.0))


# ---------------------------------------------------------------------------- the bundled flight

def ground_truth(header, recs):
    """From the world's poses alone: the closest robot pair's and robot-obstacle margin over
    their tolerance (3-D distances), whether the radio range graph was connected in every
    epoch, and the largest speed any robot showed between epochs."""
    D = header["dim"]
    q = np.array([e["robots"] for e in recs])[:, :, :D]
    prox = np.array([r["proximity"] for r in header["robots"]])
    comm = np.array([r["comm_range"] for r in header["robots"]])
    oprox = np.array([o["proximity"] for o in header["obstacles"]])
    d = np.linalg.norm(q[:, :, None] - q[:, None], axis=3)
    iu = np.triu_indices(q.shape[1], 1)
    gap = float((d[:, iu[0], iu[1]] - np.maximum(prox[iu[0]], prox[iu[1]])).min())
    o = np.array([e["obstacles"] for e in recs])[:, :, :D]
    do = np.linalg.norm(q[:, :, None] - o[:, None], axis=3)
    obs_gap = float((do - np.maximum(prox[:, None], oprox[None])).min())
    connected = True
    for k in range(len(recs)):
        adj = d[k] <= np.minimum(comm[:, None], comm[None])
        reach = np.linalg.matrix_power(adj.astype(int) + np.eye(len(adj), dtype=int), len(adj))
        connected &= bool((reach[0] > 0).all())
    speed = float((np.linalg.norm(np.diff(q, axis=0), axis=2) / header["dt"]).max())
    return gap, obs_gap, connected, speed


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_the_3d_team_flies_its_formation_through_obstacles_at_different_heights(mode):
    sc = scenario.loads(_with(FLIGHT, 'mode = "lockstep"', f'mode = "{mode}"'))
    assert validate(sc).ok
    logs = inprocess.run(sc)
    recs = [e.record for e in logs]
    assert all(r["certified"] for r in recs), [r["k"] for r in recs if not r["certified"]][:5]
    assert sum(r["contacts"] for r in recs) == 0
    gap, obs_gap, connected, speed = ground_truth(sc.header(), recs)
    assert gap > 0 and obs_gap > 0 and connected
    assert speed <= 1.0 + 1e-4  # the log rounds positions to 1e-6 m
    z = np.array([r["robots"] for r in recs])[:, :, 2]
    assert z.max() - z.min() > 3.0  # it climbed: a truly 3-D flight
    # the obstacles at the team's heights were met: within 1 m of their tolerance
    assert obs_gap < 1.0
    last = recs[-1]["progress"]
    assert last["reached"] and last["shape_error"] < 1e-3
    start = initial_state(sc)
    assert start.positions.shape == (8, 3) and make_controller(sc).dim == 3


# ---------------------------------------------------------------------------- orientation_rate

@pytest.mark.parametrize("dim", [2, 3])
def test_a_formation_turns_at_most_orientation_rate_per_epoch(dim):
    """The fixed orientation asked for is the team's best-fit yaw turned toward the goal's
    direction by at most orientation_rate dt, the same on every call of an epoch; with the
    default (inf) it is the goal's direction at once."""
    n = 4
    shape = np.array([[0, 0, 0], [1, 0, 0.5], [0, 1, 0], [1, 1, 0.5]], float)[:, :dim]
    specs = [RobotSpec(f"r{i}", 1.0, 0.3, 3.0) for i in range(n)]
    goal = Goal(shape.mean(axis=0) + np.array([-10.0, 0.0, 0.0][:dim]))  # behind: a turn of pi
    at = shape.copy()  # the shape as written: its best-fit yaw is 0
    slow = Controller(specs, shape, ControllerParams(orientation="toward_goal", orientation_rate=0.5),
                      0.1, goal=goal, dim=dim)
    first = slow.orientation_at(at)
    assert math.isclose(abs(first), 0.05, rel_tol=1e-9)  # 0.5 rad/s x 0.1 s toward pi
    assert slow.orientation_at(at) == first  # a function of the positions: calls agree
    turned = at @ np.array([[math.cos(0.3), math.sin(0.3), 0], [-math.sin(0.3), math.cos(0.3), 0],
                            [0, 0, 1]])[:dim, :dim]  # the team already turned by 0.3 rad
    assert math.isclose(slow.orientation_at(turned), 0.35, rel_tol=1e-9)
    fast = Controller(specs, shape, ControllerParams(orientation="toward_goal"), 0.1, goal=goal, dim=dim)
    assert math.isclose(abs(fast.orientation_at(at)), math.pi)
    with pytest.raises(InvalidInput, match="orientation_rate"):
        ControllerParams(orientation_rate=0.0)


def test_a_3d_scenario_turns_at_the_3d_default_rate_unless_told():
    from sdpteam.scenario import THREE_D_TURN_RATE
    assert scenario.loads(FLIGHT).controller_params().orientation_rate == THREE_D_TURN_RATE
    told = scenario.loads(_with(FLIGHT, "[controller]\n", "[controller]\norientation_rate = 2.0\n"))
    assert told.controller_params().orientation_rate == 2.0
    assert math.isinf(scenario.load("paper_formation").controller_params().orientation_rate)


def test_the_ros2_bag_of_a_3d_run_holds_the_heights(tmp_path):
    """export_rosbag2 of a 3-D run: every robot and obstacle pose at its recorded (x, y, z),
    the robot's heading (the last column of its row) as the yaw."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from sdpteam.world.record import read_run
    from sdpteam.world.rosbag import export_rosbag2
    from .test_recording import _run_dir
    d = _run_dir(tmp_path, "flight_3d", 12)
    header, epochs = read_run(d)
    assert header["dim"] == 3
    ts = get_typestore(Stores.ROS2_HUMBLE)
    got: dict[str, list] = {}
    with Reader(export_rosbag2(d)) as r:
        for c, _, raw in r.messages():
            got.setdefault(c.topic, []).append(ts.deserialize_cdr(raw, c.msgtype))
    heights = []
    for e, rob, obs in zip(epochs, got["/robots"], got["/obstacles"], strict=True):
        for pose, q in zip(rob.poses, e["robots"], strict=True):
            assert (pose.position.x, pose.position.y, pose.position.z) == pytest.approx(tuple(q[:3]))
            assert 2 * math.atan2(pose.orientation.z, pose.orientation.w) == pytest.approx(q[3], abs=1e-9)
            heights.append(pose.position.z)
        for pose, o in zip(obs.poses, e["obstacles"], strict=True):
            assert (pose.position.x, pose.position.y, pose.position.z) == pytest.approx(tuple(o))
    assert min(heights) >= 0.9 and max(heights) > 1.9  # the two layers' heights, not z = 0


@pytest.mark.parametrize("phase", ["before_report", "before_command", "after_command"])
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_3d_robot_lost_mid_flight_is_kept_clear_of_in_space(mode, phase):
    """flight_3d with robot a5 (upper layer) lost at epoch 70 in each phase of the epoch: it
    holds where its drive leaves it (a static ball over every place it can stop at), the rest
    fly on; the ground truth, at every substep, keeps every pair apart and above the floor."""
    sc = scenario.loads(_with(FLIGHT, 'mode = "lockstep"', f'mode = "{mode}"'))
    logs = inprocess.run(sc, 160, faults=[inprocess.Fault("a5", 70, phase)], keep_substeps=True)
    assert sum(e.record["contacts"] for e in logs) == 0
    prox = np.array([r.proximity for r in sc.robots])
    oprox = np.array([o.proximity for o in sc.obstacles])
    iu = np.triu_indices(len(prox), 1)
    for e in logs:
        for robots, obstacles, _ in e.substep_truth:
            q, o = np.asarray(robots)[:, :3], np.asarray(obstacles)[:, :3]
            d = np.linalg.norm(q[:, None] - q[None], axis=2)[iu]
            assert (d >= np.maximum(prox[iu[0]], prox[iu[1]]) - 1e-9).all(), e.k
            do = np.linalg.norm(q[:, None] - o[None], axis=2)
            assert (do >= np.maximum(prox[:, None], oprox[None]) - 1e-9).all(), e.k
            assert (q[:, 2] >= sc.world.floor + prox / 2 - 1e-9).all(), e.k
    after = [e.record for e in logs[71:]]
    assert np.mean([r["certified"] for r in after]) >= 0.9
    # once its drive's contingency has run out (late_windows windows in real time) it is
    # lost, and stays where it stopped
    gone = after[sc.late_windows + 2:]
    assert all(r["applied"][sc.robot_ids.index("a5")] == "lost" for r in gone)
    held = np.array([r["robots"][sc.robot_ids.index("a5")][:3] for r in gone])
    assert np.ptp(held, axis=0).max() < 1e-9


def test_contingencies_with_a_floor_count_its_height():
    """hold_clearance and extension_clearance (a late command's contingency) of robots above
    a floor: holding above it is clear; continuing a descent for more windows is clear only
    while the path stays above floor + p/2."""
    from sdpteam.coordinator.certificates import extension_clearance, hold_clearance
    team = TeamArrays((RobotSpec("a", 1.0, 0.3, 3.0), RobotSpec("b", 1.0, 0.3, 3.0)), floor=0.0)
    none = Obstacles(positions=np.zeros((0, 3)))
    start = np.array([[0.0, 0.0, 0.5], [5.0, 0.0, 0.3]])
    assert np.allclose(hold_clearance(team, start, none, 0.0, 0.1), [0.35, 0.15])
    end = start + [[0.0, 0.0, -0.1], [0.0, 0.0, 0.0]]  # a descends 0.1 m per window
    one = extension_clearance(team, start, end, none, 0.0, 0.1, 1)
    three = extension_clearance(team, start, end, none, 0.0, 0.1, 3)
    assert math.isclose(one[0], 0.5 - 0.2 - 0.15) and math.isclose(three[0], 0.5 - 0.4 - 0.15)
    assert extension_clearance(team, start, end, none, 0.0, 0.1, 4)[0] < 0  # below it by then


def test_the_3d_sweep_script_runs_a_flight_from_ground_truth():
    """scenarios/sweep_3d.py (the measurements of docs/three-d.md): one instance, its row
    with the ground-truth margins (pairs, obstacles, floor) and connectivity."""
    import re
    import subprocess
    import sys
    from pathlib import Path
    repo = Path(__file__).resolve().parent.parent
    r = subprocess.run([sys.executable, "scenarios/sweep_3d.py", "--seeds", "1", "--modes", "lockstep"],
                       capture_output=True, text=True, timeout=300, cwd=repo)
    assert r.returncode == 0, r.stderr[-2000:]
    m = re.fullmatch(r"lockstep flight\(seed=1, n=8\): certified (\d+)/300, contacts (\d+), margins ([-\d.]+) / "
                     r"([-\d.]+) / ([-\d.]+) m, connected (\w+), (\w+) \(.*\n", r.stdout)
    assert m, r.stdout
    assert int(m.group(1)) == 300 and m.group(2) == "0" and m.group(6) == "True" and m.group(7) == "reached"
    assert min(float(m.group(k)) for k in (3, 4, 5)) >= 0


# ---------------------------------------------------------------------------- coverage in space

def test_3d_directional_weights_are_the_planar_ones_in_the_plane_and_their_gradient_true():
    from sdpteam.coordinator.graphs import directional_weights, directional_weights_3d
    rng = np.random.default_rng(1)
    n, u = 4, 3
    q, th, t = rng.uniform(-2, 2, (n, 3)), rng.uniform(-3, 3, n), rng.uniform(-2, 2, (u, 3))
    fov = np.array([[4.0, -0.8, 0.8, -0.6, 0.4]] * n)
    fov[1, 3:] = [-math.pi / 2, math.pi / 2]  # every elevation
    fov[2] = np.nan  # no sensor
    rho = np.array([0.1, 0.0, 0.2])
    w, grad, gth = directional_weights_3d(q, th, fov, t, 4.0, 0.2, 0.1, rho)
    assert (w[2] == 0).all() and (w > 0.01).sum() >= 4
    eps = 1e-6
    for i in range(n):
        for a in range(3):
            moved = q.copy()
            moved[i, a] += eps
            fd = (directional_weights_3d(moved, th, fov, t, 4.0, 0.2, 0.1, rho)[0][i] - w[i]) / eps
            assert np.allclose(fd, grad[i, :, a], atol=2e-6)
        turned = th.copy()
        turned[i] += eps
        fd = (directional_weights_3d(q, turned, fov, t, 4.0, 0.2, 0.1, rho)[0][i] - w[i]) / eps
        assert np.allclose(fd, gth[i], atol=2e-6)
    # in the plane z = 0 with every elevation: the planar weights exactly
    flat_q, flat_t = q.copy(), t.copy()
    flat_q[:, 2] = flat_t[:, 2] = 0.0
    every = fov.copy()
    every[:, 3:] = [-math.pi / 2, math.pi / 2]
    w3 = directional_weights_3d(flat_q, th, every, flat_t, 4.0, 0.2, 0.1, rho)[0]
    w2 = directional_weights(flat_q[:, :2], th, every[:, :3], flat_t[:, :2], 4.0, 0.2, 0.1, rho)[0]
    assert np.array_equal(w3, w2)


def test_a_target_below_the_elevation_band_is_not_covered_and_is_named():
    """A camera looking ahead and down to 0.5 rad below the horizontal: a target ahead at
    that depression is in view; straight below the robot it is out of the band, named by
    the validation, and its weight is near 0."""
    from sdpteam.coordinator.model import FieldOfView, Targets
    from sdpteam.coordinator.graphs import directional_weights_3d
    cam = FieldOfView(6.0, -0.6, 0.6, -0.5, 0.3)
    ctrl = Controller([RobotSpec("a", 1.0, 0.3, 8.0, fov=cam)], None,
                      ControllerParams(coverage_gain=40.0, coverage_offset_range=0.5,
                                       coverage_offset_angle=0.1, coverage_epsilon=0.15), 0.1, dim=3)
    state = TeamState(np.array([[0.0, 0.0, 2.0]]), headings=np.zeros(1))
    ahead = Targets(("t",), [[4.0, 0.0, 2.0 - 4.0 * math.tan(0.3)]])
    assert ctrl.validate(state, None, ahead).ok
    below = Targets(("t",), [[0.5, 0.0, 0.0]])
    report = ctrl.validate(state, None, below)
    assert any(v.kind == "coverage" and v.subject == "t" for v in report.violations)
    fov = np.array([[6.0, -0.6, 0.6, -0.5, 0.3]])
    w_in = directional_weights_3d(state.positions, state.headings, fov, ahead.positions, 40.0, 0.5, 0.1)[0]
    w_out = directional_weights_3d(state.positions, state.headings, fov, below.positions, 40.0, 0.5, 0.1)[0]
    assert w_in[0, 0] > 0.5 and w_out[0, 0] < 1e-6


def _covered_truth(header, recs) -> float:
    """The fraction of epochs with every target in some robot's sensor, from the recorded
    poses alone: distance in space, azimuth about the yaw, elevation within the band."""
    fovs = [r["fov"] for r in header["robots"]]
    hits = []
    for e in recs:
        q, tg = np.array(e["robots"]), np.array(e["targets"])
        ok = np.zeros(len(tg), bool)
        for p, f in zip(q, fovs):
            rel = tg - p[:3]
            az = (np.arctan2(rel[:, 1], rel[:, 0]) - p[3] + math.pi) % (2 * math.pi) - math.pi
            el = np.arctan2(rel[:, 2], np.hypot(rel[:, 0], rel[:, 1]))
            ok |= ((np.linalg.norm(rel, axis=1) <= f["range"]) & (az >= f["theta_min"]) & (az <= f["theta_max"])
                   & (el >= f["phi_min"]) & (el <= f["phi_max"]))
        hits.append(ok.all())
    return float(np.mean(hits))


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_3d_team_keeps_a_ground_target_in_its_downward_cameras(mode):
    """track_3d: four aerial robots with cameras limited in azimuth and elevation follow a
    ground target on a turning path, every epoch certified, the target in view throughout
    by the recorded poses, 0 contacts, above the floor."""
    text = scenario.resolve("track_3d").read_text()
    sc = scenario.loads(_with(text, 'mode = "lockstep"', f'mode = "{mode}"'))
    assert sc.dim == 3 and sc.directional and validate(sc).ok
    logs = inprocess.run(sc)
    recs = [e.record for e in logs]
    assert all(r["certified"] for r in recs), [r["k"] for r in recs if not r["certified"]][:5]
    assert sum(r["contacts"] for r in recs) == 0
    assert _covered_truth(sc.header(), recs) == 1.0
    z = np.array([r["robots"] for r in recs])[:, :, 2]
    assert z.min() >= sc.world.floor + 0.15 - 1e-9
    t = np.array([r["targets"] for r in recs])[:, 0]
    assert np.linalg.norm(t[-1, :2] - t[0, :2]) > 8.0  # it did drive its path
    # the leader follows 2 m above it ([goal] offset): the team keeps its altitude
    assert (z.mean(axis=1)[20:] - t[20:, 2]).min() > 1.5


def test_a_follow_offset_places_the_waypoint_from_the_target():
    text = scenario.resolve("track_3d").read_text()
    sc = scenario.loads(text)
    assert list(sc.follow_offset) == [0.0, 0.0, 2.0] and sc.header()["follow_offset"] == [0.0, 0.0, 2.0]
    from sdpteam.coordinator.model import Targets
    tg = Targets(("t0",), [[1.0, 2.0, 0.3]], [[0.5, 0.0, 0.0]])
    assert np.allclose(sc.follow_waypoint(tg), [1.0 + 0.5 * sc.dt, 2.0, 2.3])
    assert np.allclose(make_controller(sc).goal.waypoint, [0.0, 0.0, 2.3])
    with pytest.raises(ScenarioError, match=r"\[goal\]\.offset: an offset is from a followed target"):
        scenario.loads(_with(FLIGHT, "waypoint = [14.0, -6.0, 4.5]", "waypoint = [14.0, -6.0, 4.5]\noffset = [0.0, 0.0, 1.0]"))
    with pytest.raises(ScenarioError, match=r"\[goal\]\.offset: expected \[x, y, z\]"):
        scenario.loads(_with(text, "offset = [0.0, 0.0, 2.0]", "offset = [0.0, 2.0]"))


@pytest.mark.parametrize("dim", [2, 3])
def test_a_target_counted_in_view_is_in_view_with_its_whole_ball(dim):
    """The coverage weight of a target whose reach is a ball (disc) of radius rho exceeds the
    gain rule's bound f_D(out) only where every point of the ball is inside the sensor,
    sampled over random sensors (wide and narrow sectors, limited and unlimited elevation
    bands), including balls over the robot's vertical axis (in the plane: robots inside the
    disc), where the target may be at any azimuth. (Shrinking the azimuth there by pi / 2
    only, as at first, certified a target behind a wide sector's camera.)"""
    from sdpteam.coordinator.graphs import directional_weights, directional_weights_3d, wrap_angle
    rng = np.random.default_rng(5)
    gamma, off_r, off_a = 20.0, 0.3, 0.1
    f_out = 1.0 / (1.0 + math.exp(gamma * min(off_r, off_a)))
    counted = near_axis = 0
    for trial in range(3000):
        q, th = rng.uniform(-1, 1, dim), rng.uniform(-math.pi, math.pi)
        half = rng.uniform(0.1, math.pi if trial % 3 == 0 else 1.5)
        centre = rng.uniform(-math.pi + half, math.pi - half) if rng.random() < 0.5 else 0.0
        band = (-math.pi / 2, math.pi / 2) if rng.random() < 0.3 else tuple(sorted(rng.uniform(-1.5, 1.5, 2)))
        f = np.array([rng.uniform(1, 4), max(-math.pi, centre - half), min(math.pi, centre + half), *band])
        rho = rng.uniform(0.0, 0.8)
        t = q + rng.normal(0, 1.5, dim)
        if trial % 4 == 1:  # over (in the plane: around) the robot
            t[:2] = q[:2] + rng.normal(0, rho, 2)
        if dim == 3:
            w = directional_weights_3d(q[None], np.array([th]), f[None], t[None], gamma, off_r, off_a,
                                       np.array([rho]))[0][0, 0]
        else:
            w = directional_weights(q[None], np.array([th]), f[None, :3], t[None], gamma, off_r, off_a,
                                    np.array([rho]))[0][0, 0]
        if w <= f_out * (1 + 1e-9):
            continue
        counted += 1
        u = rng.normal(size=(300, dim))
        u /= np.linalg.norm(u, axis=1)[:, None]
        p = np.vstack([t + u * rho * rng.uniform(0, 1, (300, 1)) ** (1 / dim), t + u * rho])
        rel = p - q
        flat = np.hypot(rel[:, 0], rel[:, 1])
        near_axis += bool(flat.min() <= rho)
        az = wrap_angle(np.arctan2(rel[:, 1], rel[:, 0]) - th)
        seen = (np.linalg.norm(rel, axis=1) <= f[0]) & (az >= f[1]) & (az <= f[2])
        if dim == 3:
            el = np.arctan2(rel[:, 2], flat)
            seen &= (el >= f[3]) & (el <= f[4])
        assert seen.all(), (trial, w, rho, f)
    assert counted > (300 if dim == 2 else 60) and near_axis > 0


def test_the_ground_truths_coverage_counts_the_elevation_band():
    from sdpteam.world.record import targets_covered
    cam = {"range": 6.0, "theta_min": -0.6, "theta_max": 0.6, "phi_min": -0.5, "phi_max": 0.3}
    pose = np.array([[0.0, 0.0, 2.0, 0.0]])
    assert targets_covered(pose, [cam], np.array([[4.0, 0.0, 2.0 - 4.0 * math.tan(0.3)]]), 3)
    assert not targets_covered(pose, [cam], np.array([[0.5, 0.0, 0.0]]), 3)  # below the band
    assert targets_covered(pose, [dict(cam, phi_min=-math.pi / 2)], np.array([[0.5, 0.0, 0.0]]), 3)
    assert not targets_covered(pose, [cam], np.array([[7.0, 0.0, 2.0]]), 3)  # beyond its range


def test_an_elevation_band_is_refused_in_a_planar_team_and_a_rounded_right_angle_taken():
    from sdpteam.coordinator.model import FieldOfView
    with pytest.raises(InvalidInput, match="robot a: fov phi_min/phi_max"):
        Controller([RobotSpec("a", 1.0, 0.3, 3.0, fov=FieldOfView(5.0, -0.6, 0.6, 0.3, 0.5))], None,
                   ControllerParams(), 0.1)
    assert FieldOfView(5.0, -0.6, 0.6, -1.5708, 0.2).phi_min == -math.pi / 2
    sc = scenario.loads(scenario.resolve("track_3d").read_text().replace("phi_min = -1.3", "phi_min = -1.5708"))
    assert sc.robots[0].fov.phi_min == -math.pi / 2


def test_a_3d_team_turned_away_from_its_target_turns_back_to_it():
    """track_3d with every camera turned 1.6 rad off: the aiming rows in the horizontal plane
    turn them back (without them the headings did not move and the target stayed lost)."""
    text = scenario.resolve("track_3d").read_text()
    for old, new in (("heading = 0.0", "heading = 1.6"), ("heading = 3.14159", "heading = -1.54159"),
                     ("heading = 1.5708", "heading = 3.1708"), ("heading = -1.5708", "heading = 0.0292")):
        text = _with(text, old, new)
    sc = scenario.loads(text)
    recs = [e.record for e in inprocess.run(sc, 40)]
    assert not recs[0]["certified"]  # lost at the start, and said so
    first = next(k for k, r in enumerate(recs) if r["certified"])
    assert first <= 10 and all(r["certified"] for r in recs[first:])
    assert sum(r["contacts"] for r in recs) == 0


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_3d_team_at_tight_spacing_lets_a_mover_through_at_every_substep(mode):
    """Eight robots in a cube 0.32 m apart (their tolerance 0.3 m), holding their place
    above a floor, and a mover declaring it may turn at once driving through the cube's
    middle: every pair, every robot and the mover, and every robot and the floor stay apart
    at every substep of the world's ground truth, 0 contacts."""
    cube = [(x, y, z) for x in (0.0, 0.32) for y in (0.0, 0.32) for z in (0.6, 0.92)]
    robots = "".join(f'[[robots]]\nid = "c{k}"\nposition = [{x}, {y}, {z}]\n' for k, (x, y, z) in enumerate(cube))
    text = f"""
[scenario]
name = "cube"
dt = 0.1
epochs = 80
[controller]
proximity_gain = 60.0
[world]
mode = "{mode}"
floor = 0.0
[goal]
waypoint = [0.16, 0.16, 0.76]
[shape]
points = [{", ".join(f"[{x}, {y}, {z}]" for x, y, z in cube)}]
[robot_defaults]
max_speed = 1.0
proximity = 0.3
comm_range = 3.0
sensing_radius = 6.0
{robots}
[[obstacles]]
id = "through"
position = [-3.0, 0.16, 0.76]
motion = "constant"
velocity = [0.6, 0.0, 0.0]
max_accel = inf
proximity = 0.3
"""
    sc = scenario.loads(text)
    logs = inprocess.run(sc, keep_substeps=True)
    assert sum(e.record["contacts"] for e in logs) == 0
    iu = np.triu_indices(8, 1)
    closest = np.inf
    for e in logs:
        for robots_, obstacles, _ in e.substep_truth:
            q, o = np.asarray(robots_)[:, :3], np.asarray(obstacles)[:, :3]
            gap = float((np.linalg.norm(q[:, None] - q[None], axis=2)[iu] - 0.3).min())
            assert gap >= -1e-9 and (np.linalg.norm(q - o, axis=1) >= 0.3 - 1e-9).all(), e.k
            assert (q[:, 2] >= 0.15 - 1e-9).all(), e.k
            closest = min(closest, gap)
    assert closest < 0.03  # the robots were at tight spacing
    o_end = np.array(logs[-1].record["obstacles"])[0]
    assert o_end[0] > 1.0  # the mover went through
    assert np.mean([e.record["certified"] for e in logs]) >= 0.9
