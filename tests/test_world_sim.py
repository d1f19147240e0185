"""The world (motions within declared bounds, drives executing command windows, the audit's
counters) and the agent core (windows, lateness, limits, order, watchdog), without
transport. Every expectation is computed here, not with the code under test."""

import math
import signal

import numpy as np
import pytest

from sdpteam.agents.core import AgentCore
from sdpteam import scenario
from sdpteam.world.core import WorldCore
from sdpteam.world.sim import Window, World

SC = """
[scenario]
name = "w"
dt = 0.5
epochs = 5
[world]
substeps = 5
[[robots]]
id = "a"
position = [0.0, 0.0]
sensing_radius = 3.0
[[robots]]
id = "b"
position = [10.0, 0.0]
[[obstacles]]
id = "still"
position = [2.0, 0.0]
proximity = 0.3
[[obstacles]]
id = "drift"
position = [0.0, 5.0]
motion = "constant"
velocity = [1.0, 0.0]
proximity = 0.3
[[obstacles]]
id = "patrol"
position = [0.0, -2.0]
motion = "waypoints"
path = [[1.0, -2.0], [0.0, -2.0]]
speed = 1.0
loop = true
proximity = 0.3
[[obstacles]]
id = "chaser"
position = [10.0, 4.0]
motion = "adversarial"
speed = 0.5
proximity = 0.3
"""


def window(epoch, start, end, v, w=0.0, reason="command"):
    return Window(epoch, start, end, v, w, reason)


def test_motions_and_robot_integration():
    w = World(scenario.loads(SC))
    w.schedule(0, window(0, 0.0, 0.5, (1.0, 0.0)))
    w.advance(0.5)
    ob = dict(zip(w.obstacles.ids, w.obstacles.positions))
    np.testing.assert_allclose(w.poses[0, :2], [0.5, 0.0])
    np.testing.assert_allclose(w.poses[1, :2], [10.0, 0.0])  # no window: holds
    np.testing.assert_allclose(ob["still"], [2.0, 0.0])
    np.testing.assert_allclose(ob["drift"], [0.5, 5.0])
    np.testing.assert_allclose(ob["patrol"], [0.5, -2.0])
    # the chaser heads for the nearest robot, b at (10, 0)
    np.testing.assert_allclose(ob["chaser"], [10.0, 3.75])
    for _ in range(3):
        w.advance(0.5)  # patrol: reaches (1, -2) at t = 1, then loops back toward (0, -2)
    np.testing.assert_allclose(dict(zip(w.obstacles.ids, w.obstacles.positions))["patrol"], [0.0, -2.0], atol=1e-9)
    assert w.t == 2.0 and w.tick == 4
    for _ in range(2):
        w.advance(0.5)  # and round again: the loop starts over at its first waypoint
    np.testing.assert_allclose(dict(zip(w.obstacles.ids, w.obstacles.positions))["patrol"], [1.0, -2.0], atol=1e-9)


def test_drives_execute_windows_exactly_and_hold_outside_them():
    """A window that starts inside an epoch (latency) moves the robot only from its start:
    the previous window runs until then; past the last window the robot holds."""
    w = World(scenario.loads(SC))
    w.schedule(0, window(0, 0.15, 0.65, (1.0, 0.0)))
    w.schedule(0, window(1, 0.65, 1.15, (0.0, 1.0)))
    w.advance(0.5)
    np.testing.assert_allclose(w.poses[0, :2], [0.35, 0.0], atol=1e-12)
    assert w.drive_at(0, 0.5).epoch == 0 and w.drive_at(0, 0.7).epoch == 1
    assert w.executed(0, 0.0, 0.5) == [(0, "command", pytest.approx(0.35))]
    w.advance(0.5)
    np.testing.assert_allclose(w.poses[0, :2], [0.5, 0.35], atol=1e-12)
    w.advance(0.5)
    np.testing.assert_allclose(w.poses[0, :2], [0.5, 0.5], atol=1e-12)  # window 1 ended at 1.15
    w.advance(0.5)
    np.testing.assert_allclose(w.poses[0, :2], [0.5, 0.5], atol=1e-12)
    assert w.drive_at(0, w.t) is None


def test_the_drive_clips_commands_to_physics_and_a_window_that_started_runs_late():
    w = World(scenario.loads(SC))  # max_speed 1 m/s (default)
    got = w.schedule(1, window(0, 0.0, 0.5, (30.0, 40.0)))
    assert got.reason == "limit" and math.hypot(*got.velocity) == pytest.approx(1.0)
    w.advance(0.5)
    late = w.schedule(1, window(0, 0.25, 0.75, (1.0, 0.0)))  # world time is already 0.5
    assert late.reason == "late" and late.start == 0.5


def test_the_drive_keeps_the_direction_it_clips_and_the_windows_it_still_needs():
    text = SC.replace('id = "a"\n', 'id = "a"\nmax_turn_rate = 0.5\n', 1)
    w = World(scenario.loads(text))
    got = w.schedule(0, window(0, 0.0, 0.5, (-30.0, 40.0), -2.0))
    assert got.velocity == pytest.approx((-0.6, 0.8)) and got.turn_rate == -0.5  # same direction, sign
    assert got.reason == "limit" and (got.start, got.end, got.epoch) == (0.0, 0.5, 0)
    # within the limits (speed exactly 1 m/s, turn 0.5 rad/s): executed as commanded
    same = w.schedule(0, window(1, 0.5, 1.0, (0.6, -0.8), 0.5))
    assert same.reason == "command" and same.velocity == (0.6, -0.8) and same.turn_rate == 0.5
    only_turn = w.schedule(0, window(2, 1.0, 1.5, (0.0, 0.0), 3.0))
    assert only_turn.reason == "limit" and only_turn.velocity == (0.0, 0.0) and only_turn.turn_rate == 0.5
    # a late window that is also too fast stays 'late' (it holds), and keeps its own clip
    late = w.schedule(1, window(0, 0.0, 0.5, (0.0, 5.0), 0.0, "late"))
    assert late.reason == "late" and late.velocity == pytest.approx((0.0, 1.0))
    # a window of an epoch the drive already has replaces it; the drive keeps them by start
    w.schedule(0, window(1, 0.5, 1.0, (0.0, 0.3)))
    assert [(x.epoch, x.velocity) for x in w.drives[0]] == [(0, (-0.6, 0.8)), (1, (0.0, 0.3)), (2, (0.0, 0.0))]
    w.advance(0.5)
    w.advance(0.5)  # world time 1.0: window 0 is over and dropped at the next schedule
    assert w.t == pytest.approx(1.0)
    w.schedule(0, window(4, 2.0, 2.5, (0.1, 0.0)))
    w.schedule(0, window(3, 1.5, 2.0, (0.2, 0.0)))
    assert [x.epoch for x in w.drives[0]] == [1, 2, 3, 4]
    # a window already marked late keeps its start (it is recorded as it was sent)
    assert w.schedule(1, window(1, 0.5, 1.0, (0.0, 0.0), 0.0, "late")).start == 0.5
    # starting within a nanosecond of now is on time
    assert w.schedule(1, window(2, 1.0 - 1e-10, 1.5, (0.1, 0.0))).reason == "command"
    assert w.schedule(1, window(3, 1.0 - 1e-8, 1.5, (0.1, 0.0))).reason == "late"
    # a late window turning too fast stays 'late' too
    assert w.schedule(0, window(5, 2.5, 3.0, (0.0, 0.0), 9.0, "late")).reason == "late"


def test_the_drive_clips_to_each_robots_own_speed():
    w = World(scenario.loads(SC.replace('id = "b"\n', 'id = "b"\nmax_speed = 2.0\n', 1)))
    got = w.schedule(1, window(0, 0.0, 0.5, (6.0, -8.0)))
    assert got.reason == "limit" and got.velocity == pytest.approx((1.2, -1.6))
    assert w.schedule(0, window(0, 0.0, 0.5, (6.0, -8.0))).velocity == pytest.approx((0.6, -0.8))


def _bounded(text):
    return scenario.loads(SC.split("[[obstacles]]")[0] + text)


@pytest.mark.parametrize("motion", [
    'motion = "waypoints"\npath = [[3.0, 0.0], [3.0, 3.0], [0.0, 3.0], [0.0, 0.0]]\nloop = true\nspeed = 1.5',
    'motion = "adversarial"\nspeed = 1.2',
])
@pytest.mark.parametrize("accel", [0.8, 4.0, math.inf])
def test_every_motion_stays_within_its_declared_bounds(motion, accel):
    """Waypoints that turn and chasers that re-aim: speed never above max_speed, and with an
    acceleration bound the path never leaves o + v t +- A t^2 / 2 from any observation."""
    accel_line = f"max_accel = {accel}" if math.isfinite(accel) else "max_accel = inf"
    sc = _bounded(f'[[obstacles]]\nid = "m"\nposition = [1.0, 1.0]\nproximity = 0.3\n{motion}\n{accel_line}\n')
    w = World(sc)
    w.schedule(0, window(0, 0.0, 100.0, (0.6, 0.8)))  # a moving robot to chase
    track, vel = [w.obstacles.positions[0].copy()], [w.obstacles.velocities[0].copy()]
    for _ in range(60):
        w.advance(0.5)
        track.append(w.obstacles.positions[0].copy())
        vel.append(w.obstacles.velocities[0].copy())
    track, vel = np.array(track), np.array(vel)
    vmax = sc.obstacles[0].max_speed
    assert (np.linalg.norm(vel, axis=1) <= vmax + 1e-12).all()
    step = np.linalg.norm(np.diff(track, axis=0), axis=1)
    assert (step <= vmax * 0.5 + 1e-12).all() and step.max() > 0.5 * vmax * 0.5
    if math.isfinite(accel):
        for k in range(0, 50, 7):  # from each observation, over the next few epochs
            for j in range(1, 6):
                t = 0.5 * j
                dev = np.linalg.norm(track[k + j] - track[k] - vel[k] * t)
                assert dev <= 0.5 * accel * t * t + 1e-9, (k, j, dev)
        turns = np.linalg.norm(np.diff(vel, axis=0), axis=1)
        assert (turns <= accel * 0.5 + 1e-9).all() and turns.max() > 0.1


def test_a_motion_faster_than_its_declared_bound_is_refused():
    with pytest.raises(scenario.ScenarioError, match=r"obstacles\[0\] \(m\).*above its declared max_speed"):
        _bounded('[[obstacles]]\nid = "m"\nposition = [1.0, 1.0]\nproximity = 0.3\n'
                 'motion = "constant"\nvelocity = [0.6, 0.8]\nmax_speed = 0.9\n')
    with pytest.raises(scenario.ScenarioError, match="max_speed"):
        _bounded('[[obstacles]]\nid = "m"\nposition = [1.0, 1.0]\nproximity = 0.3\n'
                 'motion = "adversarial"\nspeed = 2.0\nmax_speed = 1.0\n')
    with pytest.raises(scenario.ScenarioError, match="physical bound"):
        _bounded('[[obstacles]]\nid = "m"\nposition = [1.0, 1.0]\nproximity = 0.3\n'
                 'motion = "constant"\nvelocity = [1e160, 0.0]\n')


def test_sensing_is_relative_and_within_radius_with_the_bounds():
    w = World(scenario.loads(SC))
    obs, tgs = w.sense(0)  # a at origin with radius 3: still (2 m) and patrol (2 m)
    got = {s.id: s for s in obs}
    assert set(got) == {"still", "patrol"} and tgs == []
    assert got["still"].position == (2.0, 0.0) and got["still"].proximity == 0.3
    assert got["still"].max_speed == 0.0 and got["still"].max_accel == 0.0
    assert got["patrol"].max_speed == 1.0 and got["patrol"].max_accel == math.inf
    obs_b, _ = w.sense(1)
    by_id = {s.id: s for s in obs_b}  # b at (10, 0), default radius 10 m
    assert set(by_id) == {"still", "chaser"}
    assert by_id["chaser"].velocity[1] < 0  # velocity estimate: toward b


CONTACT = """
[scenario]
name = "c"
dt = 0.5
epochs = 3
[world]
substeps = 5
[[robots]]
id = "a"
position = [0.0, 0.0]
[[robots]]
id = "b"
position = [1.0, 0.0]
[[obstacles]]
id = "rock"
position = [0.0, 2.0]
proximity = 0.5
"""


def test_the_world_core_audits_with_the_scenario_margin_and_counts_a_lone_late_window():
    """[world].audit_margin is what the FCL audit subtracts from a pair's tolerance; a single
    robot's single late window is the whole late fraction."""
    text = CONTACT.replace("substeps = 5", "substeps = 5\naudit_margin = 0.05").replace(
        "position = [1.0, 0.0]", "position = [0.27, 0.0]")  # 0.27 m apart, tolerance 0.3 m
    assert WorldCore(scenario.loads(text)).step(0, None)["contacts"] == 0  # 0.27 >= 0.3 - 0.05
    assert WorldCore(scenario.loads(text.replace("0.05", "0.01"))).step(0, None)["contacts"] == 5  # each substep
    lone = WorldCore(scenario.loads("[scenario]\nname = \"l\"\ndt = 0.5\nepochs = 1\n"
                                    "[[robots]]\nid = \"a\"\nposition = [0.0, 0.0]\n"))
    lone.schedule("a", 0, (0.0, 0.0), 0.0, "late", (0.0, 0.5), 0.6)
    lone.step(0, None)
    assert lone.summary()["late_fraction"] == 1.0


def test_a_late_window_holds_whatever_it_carries_and_both_count_their_latency():
    core = WorldCore(scenario.loads(CONTACT))
    late = core.schedule("a", 0, (0.5, 0.2), 0.3, "late", (0.0, 0.5), 0.7)
    assert (late.velocity, late.turn_rate, late.reason) == ((0.0, 0.0), 0.0, "late")
    fast = core.schedule("b", 0, (0.0, 3.0), 0.0, "command", (0.0, 0.5), 0.04)  # 3 m/s > 1 m/s
    assert fast.reason == "limit" and fast.velocity == pytest.approx((0.0, 1.0))
    rec = core.step(0, None)
    assert rec["applied"] == ["late", "limit"] and rec["late"] == ["a"]
    assert core.world.poses[0, :2] == pytest.approx([0.0, 0.0])  # the late robot held
    s = core.summary()
    # a late command's latency is measured too: leaving it out would hide what made it late
    assert s["latency_s"]["median"] == pytest.approx((0.7 + 0.04) / 2)
    assert s["latency_s"]["max"] == pytest.approx(0.7)


def test_the_world_core_counts_and_logs_forced_contacts():
    """Two robots driven into each other and one into a rock: the audit counts every
    contact substep, logs the pairs, and an epoch with a contact is never logged certified
    as executed unless the certificate was wrong (counted separately)."""
    core = WorldCore(scenario.loads(CONTACT))
    core.schedule("a", 0, (0.8, 0.0), 0.0, "command", (0.0, 0.5), 0.0)
    core.schedule("b", 0, (-0.8, 0.0), 0.0, "command", (0.0, 0.5), 0.0)
    # distances over the 5 substeps: 0.84, 0.68, 0.52, 0.36, 0.20 m against 0.3 m
    rec = core.step(0, {"certified": True, "active": ["a", "b"], "status": "optimal"})
    assert rec["contacts"] == 1 and core.contacts == 1
    assert core.contact_log[0]["a"] == "a" and core.contact_log[0]["b"] == "b"
    assert core.contact_log[0]["distance"] == pytest.approx(0.2)
    assert rec["certified"] is True and core.wrong_certificates == 1  # as executed: a wrong claim
    assert core.summary()["wrong_certificates"] == 1 and len(core.summary()["contacts"]) == 1
    core.schedule("a", 1, (0.0, 3.0), 0.0, "limit", (0.5, 1.0), 0.0)  # clipped to 1 m/s
    rec = core.step(1, {"certified": True, "active": ["a", "b"], "status": "optimal"}, lost={"b"})
    assert rec["applied"] == ["limit", "lost"]
    assert rec["certified"] is False  # a clipped command is not what was certified
    assert rec["contacts"] >= 1 and core.contacts == 1 + rec["contacts"]
    assert core.wrong_certificates == 1
    assert core.summary()["collisions"] == core.contacts
    assert core.summary()["min_separation"]["robot_robot"] == pytest.approx(0.2)


def test_an_epoch_is_certified_only_as_executed():
    """With a latency allowance an epoch holds the tail of the previous window: it is
    certified only if both windows were executed as certified, and a late command is named."""
    sc = scenario.loads(CONTACT.replace("substeps = 5", "substeps = 5\nlatency = 0.1"))
    core = WorldCore(sc)
    diag = {"certified": True, "active": ["a", "b"], "status": "optimal",
            "committed": {"passed": True}}
    for rid in ("a", "b"):
        core.schedule(rid, 0, (0.0, 0.1), 0.0, "command", (0.1, 0.6), 0.01)
    assert core.step(0, diag)["certified"] is True
    core.schedule("a", 1, (0.0, 0.1), 0.0, "command", (0.6, 1.1), 0.02)
    core.schedule("b", 1, (0.0, 0.0), 0.0, "late", (0.6, 1.1), 0.2)
    rec = core.step(1, diag)
    assert rec["certified"] is False and rec["late"] == ["b"] and rec["applied"] == ["command", "late"]
    core.schedule("a", 2, (0.0, 0.1), 0.0, "command", (1.1, 1.6), 0.02)
    core.schedule("b", 2, (0.0, 0.1), 0.0, "command", (1.1, 1.6), 0.02)
    rec = core.step(2, diag)
    assert rec["claimed_certified"] is True and rec["certified"] is False  # its head was window 1
    assert core.step(3, None)["status"] == "no_diagnostics"
    s = core.summary()
    assert s["late_windows"] == {"b": 1}
    # latencies of every delivered command, the late one's (0.2 s) included
    lat = np.array([0.01, 0.01, 0.02, 0.2, 0.02, 0.02])
    assert s["latency_s"] == {"allowance": 0.1, "median": pytest.approx(0.02),
                              "p90": pytest.approx(np.percentile(lat, 90)), "max": pytest.approx(0.2)}
    assert s["late_fraction"] == pytest.approx(1 / (4 * 2))
    assert s["wrong_certificates"] == 0 and s["contacts"] == [] and s["collisions"] == 0
    empty = WorldCore(sc).summary()
    assert empty["latency_s"] == {"allowance": 0.1, "median": None, "p90": None, "max": None}
    assert empty["late_fraction"] == 0.0


def _certs(**passed):
    return {name: {"value": 1.0, "threshold": 0.0, "margin": 1.0, "linearized": 1.0, "passed": ok}
            for name, ok in passed.items()}


@pytest.mark.parametrize("certificates, cause", [
    (_certs(proximity=True, clearance=True, network=True, coverage=False), "coverage"),
    (_certs(proximity=True, network=False, range_links=False), "connectivity"),
    (_certs(proximity=True, network=False, coverage=False), "connectivity+coverage"),
    (_certs(proximity=False, coverage=False), "safety"),
    (_certs(clearance=False), "safety"),
    ({}, "safety"),  # nothing named: nothing said the step was safe
    ("garbage", "safety"),
])
def test_failed_certificates_are_grouped_by_what_they_certify(certificates, cause):
    from sdpteam.world.record import failed_kind
    assert failed_kind(certificates) == cause


def test_each_uncertified_epoch_is_recorded_with_its_cause_and_counted_in_the_summary():
    """Window 0 fails coverage alone; window 1 is certified, but its head runs window 0's
    step (the latency allowance), so it inherits the cause; window 2 is certified but one
    command came late (execution); window 3 fails a collision certificate; window 4's
    certified step runs as planned, but its head (window 3) was not: safety."""
    sc = scenario.loads(CONTACT.replace("substeps = 5", "substeps = 5\nlatency = 0.1"))
    core = WorldCore(sc)
    ok = {"certified": True, "active": ["a", "b"], "status": "optimal", "committed": {"passed": True},
          "certificates": _certs(proximity=True, coverage=True)}
    coverage = {**ok, "certified": False, "status": "uncertified_step",
                "certificates": _certs(proximity=True, coverage=False)}
    unsafe = {**ok, "certified": False, "status": "uncertified_step",
              "certificates": _certs(proximity=False, coverage=True)}
    for k, diag in enumerate([coverage, ok, ok, unsafe, ok, ok]):
        for rid in ("a", "b"):
            reason = "late" if (k, rid) == (2, "b") else "command"
            core.schedule(rid, k, (0.0, 0.0), 0.0, reason, (0.1 + 0.5 * k, 0.6 + 0.5 * k), 0.01)
        core.step(k, diag)
    assert [e["uncertified"] for e in core.epochs] == [
        "coverage", "coverage", "execution", "safety", "safety", None]
    assert [e["certified"] for e in core.epochs] == [False] * 5 + [True]
    s = core.summary()
    assert s["uncertified"] == {"coverage": 2, "execution": 1, "safety": 2}
    from sdpteam.launch import summary_line
    assert "(not certified: 2 coverage only, 2 safety, 1 execution)" in summary_line(s)


def test_a_window_whose_head_ran_an_unsafe_step_is_unsafe_whatever_its_own_cause():
    """Window 0 fails a collision certificate; window 1 fails only coverage, but its head
    runs window 0's step: safety, not coverage. Window 2 fails connectivity, its head ran a
    coverage-only step: both. Window 3's own step is fine, its head failed connectivity."""
    sc = scenario.loads(CONTACT.replace("substeps = 5", "substeps = 5\nlatency = 0.1"))
    core = WorldCore(sc)
    base = {"certified": False, "active": ["a", "b"], "status": "uncertified_step", "committed": {"passed": True}}
    steps = [{**base, "certificates": _certs(proximity=False, coverage=True)},
             {**base, "certificates": _certs(proximity=True, coverage=False)},
             {**base, "certificates": _certs(proximity=True, network=False, coverage=True)},
             {**base, "certified": True, "status": "optimal", "certificates": _certs(proximity=True)}]
    for k, diag in enumerate(steps):
        for rid in ("a", "b"):
            core.schedule(rid, k, (0.0, 0.0), 0.0, "command", (0.1 + 0.5 * k, 0.6 + 0.5 * k), 0.01)
        core.step(k, diag)
    assert [e["uncertified"] for e in core.epochs] == [
        "safety", "safety", "connectivity+coverage", "connectivity"]


@pytest.mark.parametrize("summary", [{"uncertified": ["safety"]}, {"uncertified": {"safety": "x"}},
                                     {"uncertified": "coverage"}])
def test_a_malformed_uncertified_count_prints_nothing_and_never_raises(summary):
    from sdpteam.launch import uncertified_detail
    assert uncertified_detail(summary) == ""


def test_latency_percentiles_of_the_summary():
    core = WorldCore(scenario.loads(CONTACT))
    dt = core.scenario.dt
    for k, lat in enumerate(np.linspace(0.0, 0.09, 10)):
        core.schedule("a", k, (0.0, 0.0), 0.0, "command", (dt * k, dt * (k + 1)), float(lat))
        core.step(k, None)
    lat = core.summary()["latency_s"]
    assert lat["median"] == pytest.approx(0.045) and lat["p90"] == pytest.approx(0.081)
    assert lat["max"] == pytest.approx(0.09)


def agent(**kw):
    return AgentCore("r0", max_speed=1.0, max_turn_rate=0.1, watchdog=0.5, **kw)


def cmd(a, epoch, seq, v, t=0.0, window=(0.0, 0.1), now=0.0, robot="r0", w=0.0, term=1, observed=True):
    """Offer a command; observed: the agent has observed the epoch's world tick (as it has
    whenever the coordinator could compute the command), else its tick is left alone."""
    if observed:
        a.tick = max(a.tick if a.tick is not None else epoch, epoch)
    return a.on_command(robot, epoch, seq, v, w, t, window, now, term)


def test_agent_core_limits_order_and_invalid_commands():
    a = agent()
    verdict, out = cmd(a, 0, 5, (3.0, 4.0), w=1.0)
    assert verdict == "accepted" and out.reason == "limit"
    np.testing.assert_allclose(out.velocity, (0.6, 0.8))
    assert out.turn_rate == 0.1 and (out.window_start, out.window_end) == (0.0, 0.1)
    assert cmd(a, 0, 5, (0.1, 0.0))[0] == "stale"  # same sequence number: a replay
    assert cmd(a, 0, 4, (0.1, 0.0))[0] == "stale"  # older sequence number of the same epoch
    assert cmd(a, 2, 9, (0.1, 0.0), robot="r1")[0] == "wrong_robot"
    assert cmd(a, 2, 6, (float("nan"), 0.0))[0] == "invalid"
    assert cmd(a, 2, 7, (0.1, 0.0), t=0.2, window=(0.1, 0.3))[0] == "invalid"  # window before its observation
    assert cmd(a, 2, 8, (0.1, 0.0), t=0.2, window=(0.3, 0.3))[0] == "invalid"  # empty window
    verdict, out = cmd(a, 2, 9, (0.1, 0.0), t=0.2, window=(0.2, 0.3))
    assert verdict == "accepted" and out.reason == "command" and out.velocity == (0.1, 0.0)
    assert a.dropped == {"stale": 2, "wrong_robot": 1, "invalid": 3, "late": 0, "out_of_window": 0}


def test_agent_core_accepts_epochs_only_next_to_the_observed_tick():
    a = agent()
    assert cmd(a, 0, 1, (0.1, 0.0), observed=False)[0] == "out_of_window"  # nothing observed yet
    a.on_observation(0.5, now=0.0, tick=5)
    assert cmd(a, 7, 2, (0.1, 0.0), observed=False)[0] == "out_of_window"  # two ahead
    assert cmd(a, 2**64 - 1, 2**64 - 1, (0.1, 0.0), observed=False)[0] == "out_of_window"
    assert cmd(a, 3, 3, (0.1, 0.0), observed=False)[0] == "out_of_window"  # two behind
    assert cmd(a, 4, 4, (0.1, 0.0), t=0.4, window=(0.5, 0.6), observed=False)[0] == "accepted"
    assert cmd(a, 6, 5, (0.1, 0.0), t=0.6, window=(0.6, 0.7), observed=False)[0] == "accepted"
    # a huge seq within an epoch blocks that epoch only: the next epoch is newer
    assert cmd(a, 6, 2**64 - 1, (0.1, 0.0), t=0.6, window=(0.6, 0.7), observed=False)[0] == "accepted"
    a.on_observation(0.6, now=0.1, tick=6)
    assert cmd(a, 7, 1, (0.2, 0.0), t=0.7, window=(0.7, 0.8), observed=False)[0] == "accepted"
    a.on_observation(0.4, now=0.2, tick=4)  # an old observation does not move the tick back
    assert a.tick == 6 and a.dropped["out_of_window"] == 4


def test_agent_core_follows_the_newest_term_within_its_window():
    a = agent()
    assert cmd(a, 10, 100, (0.1, 0.0), term=1)[0] == "accepted" and a.term == 1
    # a newer coordinator (term 2) restarts its counters: accepted though its seq is lower
    assert cmd(a, 10, 1, (0.2, 0.0), term=2)[0] == "accepted" and a.term == 2
    assert cmd(a, 11, 101, (0.3, 0.0), term=1)[0] == "stale"  # the old coordinator is out
    assert cmd(a, 11, 2, (0.3, 0.0), term=2 + 5)[0] == "out_of_window"  # a term far ahead
    assert cmd(a, 11, 2, (0.3, 0.0), term=2 + 4)[0] == "accepted" and a.term == 6
    assert cmd(a, 11, 3, (0.3, 0.0), term=2**64 - 1)[0] == "out_of_window"
    assert a.term == 6 and a.dropped == {"stale": 1, "wrong_robot": 0, "invalid": 0, "late": 0,
                                          "out_of_window": 2}


def test_agent_core_refuses_commands_that_miss_their_window_in_real_time():
    a = agent(realtime=True)
    assert cmd(a, 0, 1, (0.5, 0.0), window=(0.05, 0.15), now=10.0)[0] == "late"  # no clock yet
    a.on_observation(0.0, now=10.002)  # world time 0 reached us at own time 10.002
    a.on_observation(0.1, now=10.101)  # a faster delivery: offset 10.001
    assert a.world_time(10.2) == pytest.approx(0.199)
    verdict, out = cmd(a, 1, 2, (0.5, 0.0), t=0.1, window=(0.15, 0.25), now=10.13)
    assert verdict == "accepted" and out.latency == pytest.approx(0.029)
    verdict, out = cmd(a, 2, 3, (0.5, 0.0), t=0.2, window=(0.25, 0.35), now=10.26)
    assert verdict == "late" and out.reason == "late" and out.velocity == (0.0, 0.0)
    assert out.latency == pytest.approx(0.059) and a.dropped["late"] == 2
    assert a.latencies == [pytest.approx(0.029)]


def test_agent_core_watchdog_stops_once_per_command():
    from sdpteam.agents.core import AppliedCommand
    a = agent()
    assert a.watchdog_stop(0.0) is None  # no command yet: nothing to stop
    a.on_observation(2.0, now=0.0)
    cmd(a, 3, 1, (0.5, 0.0), t=2.0, window=(2.0, 2.1), now=0.0)
    assert a.watchdog_stop(0.5) is None  # exactly the watchdog: still fresh
    stop = a.watchdog_stop(0.51)
    # a full stop from the world time it knows, for one watchdog period, of the last command
    assert stop == AppliedCommand((0.0, 0.0), 0.0, "watchdog", 3, 1, 2.0, 2.5, 0.0)
    assert a.watchdog_stop(0.9) is None  # announced once
    cmd(a, 4, 2, (0.5, 0.0), t=2.0, window=(2.1, 2.2), now=1.0)
    assert a.watchdog_stop(1.2) is None and a.watchdog_stop(1.6).seq == 2
    rt = agent(realtime=True)
    rt.on_observation(5.0, now=100.0)
    cmd(rt, 0, 7, (0.5, 0.0), t=5.0, window=(5.05, 5.15), now=100.01)
    assert rt.watchdog_stop(101.0) == AppliedCommand((0.0, 0.0), 0.0, "watchdog", 0, 7, 6.0, 6.5, 0.0)


def _mover(text):
    return scenario.loads(SC.split("[[obstacles]]")[0] + "[[obstacles]]\n" + text)


def test_a_looping_patrol_visits_its_waypoints_in_order_lap_after_lap():
    sc = _mover('id = "p"\nposition = [0.0, -2.0]\nproximity = 0.3\nmotion = "waypoints"\n'
                'path = [[1.0, -2.0], [1.0, -1.0], [0.0, -2.0]]\nspeed = 1.0\nloop = true\n')
    w = World(sc)
    seen = []
    for _ in range(40):  # every substep of 0.05 s
        w.advance(0.25, lambda world: seen.append(tuple(np.round(world.obstacles.positions[0], 9))))
    corners = [(1.0, -2.0), (1.0, -1.0), (0.0, -2.0)]
    visits = [corners.index(p) for p in seen if p in corners]
    assert len(visits) >= 6 and visits[:6] == [0, 1, 2, 0, 1, 2]


def test_an_open_path_ends_on_its_last_waypoint_and_stops_within_the_bounds():
    for accel in ("inf", "0.5"):
        sc = _mover('id = "p"\nposition = [0.0, 0.0]\nproximity = 0.3\nmotion = "waypoints"\n'
                    f'path = [[2.0, 0.0], [2.0, 2.0]]\nspeed = 1.0\nmax_accel = {accel}\n')
        w = World(sc)
        a = sc.obstacles[0].max_accel
        prev_v = w.obstacles.velocities[0].copy()
        for _ in range(200):
            w.advance(0.1)
            v = w.obstacles.velocities[0]
            assert np.linalg.norm(v) <= 1.0 + 1e-12
            if np.isfinite(a):
                assert np.linalg.norm(v - prev_v) <= a * 0.1 / 5 * 5 + 1e-12
            prev_v = v.copy()
        np.testing.assert_allclose(w.obstacles.positions[0], [2.0, 2.0], atol=2e-3)
        assert np.linalg.norm(w.obstacles.velocities[0]) < 2e-3  # it stopped there
        assert w.obstacles.velocities.shape == (1, 2)


def test_a_patrol_with_an_acceleration_bound_still_follows_its_path():
    """With a finite acceleration bound a leg ends within one substep's travel of its
    waypoint, and the mover turns along a curve toward the next: it passes close to every
    waypoint, in order."""
    sc = _mover('id = "p"\nposition = [0.0, 0.0]\nproximity = 0.3\nmotion = "waypoints"\n'
                'path = [[3.0, 0.0], [3.0, 3.0], [0.0, 3.0], [0.0, 0.0]]\nspeed = 1.0\nloop = true\n'
                'max_accel = 2.0\n')
    w = World(sc)
    track = []
    for _ in range(100):
        w.advance(0.5)
        track.append(w.obstacles.positions[0].copy())
    track = np.array(track)
    corners = np.array([[3.0, 0.0], [3.0, 3.0], [0.0, 3.0], [0.0, 0.0]])
    near = np.linalg.norm(track[:, None] - corners[None], axis=2).min(axis=0)
    assert (near < 0.5).all(), near
    first = [int(np.argmax(np.linalg.norm(track - c, axis=1) < 0.5)) for c in corners]
    assert first == sorted(first)  # in order


def test_the_world_core_knows_which_windows_each_drive_has():
    core = WorldCore(scenario.loads(CONTACT))
    assert not core.scheduled("a", 0)
    core.schedule("a", 0, (0.1, 0.0), 0.0, "command", (0.0, 0.5), 0.0)
    core.schedule("b", 0, (0.0, 0.0), 0.0, "late", (0.0, 0.5), 0.3)  # a refusal is a window too
    assert core.scheduled("a", 0) and core.scheduled("b", 0) and not core.scheduled("a", 1)
    assert core.schedule("a", 1, (0.0, 0.0), 0.0, "watchdog", (0.1, 0.6), 0.0) is None
    assert core.scheduled("a", 0)  # a watchdog stop cancels only windows not yet started
    core.schedule("a", 2, (0.1, 0.0), 0.0, "command", (0.5, 1.0), 0.0)
    core.schedule("a", 3, (0.0, 0.0), 0.0, "watchdog", (0.2, 0.7), 0.0)
    assert not core.scheduled("a", 2) and core.scheduled("a", 0)


def test_the_epoch_record_is_the_run_directorys_contract():
    sc = scenario.loads(CONTACT.replace("substeps = 5", "substeps = 5\nlatency = 0.1"))
    core = WorldCore(sc)
    diag = {"certified": True, "active": ["a", "b"], "status": "optimal", "committed": {"passed": True},
            "lambda2": {"proximity": 2.5, "network": 0.4, "coverage": None}, "solve_ms": 1.5,
            "epoch_ms": 2.5, "terms": {"goal": 3.0}, "certificates": {"clearance": {"passed": True}},
            "epoch": 0, "hold_covered": ["b"], "waypoint": [3.0, 4.0],
            "progress": {"stalled": False, "mode": "formation"}}
    core.schedule("a", 0, (0.0, 0.2), 0.0, "command", (0.1, 0.6), 0.01)
    truth = core.world.snapshot()
    rec = core.step(0, diag)
    assert rec == {
        "k": 0, **truth, "lambda2": diag["lambda2"], "status": "optimal", "certified": True,
        "claimed_certified": True, "uncertified": None, "solve_ms": 1.5, "epoch_ms": 2.5,
        "terms": {"goal": 3.0}, "certificates": diag["certificates"], "contacts": 0, "applied": ["command", "none"],
        "executed": [[[0, "command"]], []], "late": [], "uncovered": [], "commanded": ["a", "b"],
        "diagnostics_epoch": 0, "progress": diag["progress"], "waypoint": [3.0, 4.0],
    }  # b held without a command, and holding b was covered: still certified
    none = core.step(1, None)
    assert none["lambda2"] == {"proximity": None, "network": None, "coverage": None}
    assert (none["status"], none["certified"], none["claimed_certified"]) == ("no_diagnostics", False, False)
    assert none["solve_ms"] is None and none["terms"] == {} and none["certificates"] == {}
    assert none["diagnostics_epoch"] is None and none["commanded"] == []
    assert none["progress"] is None and none["waypoint"] is None
    assert none["executed"] == [[[0, "command"]], []]  # a's window 0 ran into epoch 1's head


def test_certified_as_executed_in_every_case():
    sc = scenario.loads(CONTACT.replace("substeps = 5", "substeps = 5\nlatency = 0.1"))
    base = {"certified": True, "active": ["a", "b"], "status": "optimal", "committed": {"passed": True}}

    def epoch0(reasons, covered=(), **diag):
        core = WorldCore(sc)
        for rid, reason in zip(("a", "b"), reasons):
            if reason is not None:
                core.schedule(rid, 0, (0.0, 0.0), 0.0, reason, (0.1, 0.6), 0.0)
        return core.step(0, {**base, "hold_covered": list(covered), **diag})["certified"]

    assert epoch0(["command", "command"])
    assert not epoch0(["command", "limit"], covered=["b"])  # clipped: not what was certified
    assert not epoch0(["command", "late"])  # held for a late command, not covered
    assert epoch0(["command", "late"], covered=["b"])  # held, and holding was covered
    assert epoch0(["command", None], covered=["b"])  # no command reached it: held, covered
    assert not epoch0(["command", None])
    assert not epoch0(["command", "command"], certified=False)
    assert not epoch0(["command", "command"], committed={"passed": False})  # epoch 0's head
    assert not epoch0(["command", "command"], committed=None)
    no_claim = {k: v for k, v in base.items() if k != "certified"}
    core = WorldCore(sc)
    assert not core.step(0, no_claim)["certified"]  # no claim is no certificate
    # a later epoch's head is the previous window: unknown before it was recorded
    core = WorldCore(sc)
    assert not core.step(1, base)["certified"]
    # two late windows of one robot count twice; two wrong certificates twice
    core = WorldCore(scenario.loads(CONTACT))
    for k in range(2):
        core.schedule("b", k, (0.0, 0.0), 0.0, "late", (0.5 * k, 0.5 * k + 0.5), 0.2)
        core.schedule("a", k, (0.0, 0.0), 0.0, "command", (0.5 * k, 0.5 * k + 0.5), 0.0)
        core.step(k, base)
    assert core.late == {"b": 2}
    wrong = WorldCore(scenario.loads(CONTACT))
    for k in range(2):
        for rid, v in (("a", 1.0), ("b", -1.0)):
            wrong.schedule(rid, k, (0.0 if k else v, 0.0), 0.0, "command", (0.5 * k, 0.5 * k + 0.5), 0.0)
        wrong.world.poses[:, :2] = [[0.0, 0.0], [0.1, 0.0]] if k else wrong.world.poses[:, :2]
        wrong.step(k, {**base, "committed": None})
    assert wrong.wrong_certificates == 2


def test_agent_core_in_full():
    from sdpteam.agents.core import AppliedCommand
    with pytest.raises(ValueError, match=r"^watchdog must be > 0 seconds$"):
        AgentCore("r0", 1.0, 0.1, watchdog=0.0)
    a = agent()
    for _ in range(2):
        cmd(a, 0, 1, (0.1, 0.0), robot="r9")
    assert a.dropped["wrong_robot"] == 2
    # a command with no world clock yet, in lockstep: on time, no latency measured
    verdict, out = cmd(a, 0, 0, (0.3, 0.4), t=0.0, window=(0.0, 0.1), w=0.05)
    assert out == AppliedCommand((0.3, 0.4), 0.05, "command", 0, 0, 0.0, 0.1, 0.0)
    # exactly at the limits is as commanded, not clipped
    _, out = cmd(a, 1, 1, (0.6, 0.8), w=-0.1)
    assert out.reason == "command" and out.velocity == (0.6, 0.8) and out.turn_rate == -0.1
    _, out = cmd(a, 1, 2, (0.6, 0.81))  # a newer seq of the same epoch is taken
    assert out.reason == "limit" and out.epoch == 1 and out.seq == 2
    # the watchdog's stop after a command of seq 0 names it, from world time 0 without a clock
    b = agent()
    cmd(b, 0, 0, (0.1, 0.0))
    assert b.watchdog_stop(1.0) == AppliedCommand((0.0, 0.0), 0.0, "watchdog", 0, 0, 0.0, 0.5, 0.0)
    # real time: exactly at the window start is on time, a microsecond later is late
    rt = agent(realtime=True)
    rt.on_observation(1.0, now=50.0)
    rt.on_observation(1.1, now=50.3)  # slower delivery: the offset keeps the fastest
    rt.on_observation(0.9, now=50.4)  # an old observation out of order: world time keeps 1.1
    assert rt.world_time(50.05) == pytest.approx(1.05)
    assert cmd(rt, 0, 0, (0.1, 0.0), t=1.0, window=(1.05, 1.15), now=50.05)[0] == "accepted"
    verdict, out = cmd(rt, 1, 1, (0.1, 0.0), t=1.0, window=(1.05, 1.15), now=50.050001)
    assert verdict == "late"
    assert out == AppliedCommand((0.0, 0.0), 0.0, "late", 1, 1, 1.05, 1.15, pytest.approx(0.050001))
    lock = agent()
    lock.on_observation(2.0, now=0.0)
    lock.on_observation(1.5, now=1.0)
    assert lock.world_time(99.0) == 2.0  # lockstep: the newest observation's time


def test_snapshot_drive_and_sensing_boundaries():
    w = World(scenario.loads(SC))
    w.poses[0, :2] = [1.23456789, -0.5]
    w.t = 0.1234567891234
    snap = w.snapshot()
    assert set(snap) == {"t", "robots", "obstacles", "targets"}
    assert snap["t"] == 0.123456789 and snap["robots"][0][:2] == [1.234568, -0.5]
    assert snap["obstacles"][0] == [2.0, 0.0] and snap["targets"] == []
    w.obstacles.positions[0] = [2.0000004, 1e-7]
    assert w.snapshot()["obstacles"][0] == [2.0, 0.0]
    # a window covers [start, end): at its end the next one (or nothing) drives
    w.schedule(1, window(0, 0.5, 1.0, (0.1, 0.0)))
    w.schedule(1, window(1, 1.0, 1.5, (0.2, 0.0)))
    assert w.drive_at(1, 0.5).epoch == 0 and w.drive_at(1, 1.0).epoch == 1
    assert w.drive_at(1, 0.4999) is None and w.drive_at(1, 1.5) is None
    # sensing includes an obstacle exactly at the sensing radius (3 m for robot a)
    w.obstacles.positions[0] = [3.0, 0.0]
    w.poses[0, :2] = [0.0, 0.0]
    assert "still" in {s.id for s in w.sense(0)[0]}


def test_an_open_path_keeps_its_speed_through_corners_and_never_overshoots_its_end():
    sc = _mover('id = "p"\nposition = [0.0, 0.0]\nproximity = 0.3\nmotion = "waypoints"\n'
                'path = [[3.0, 0.0], [3.0, 3.0], [0.0, 3.0]]\nspeed = 1.0\nmax_accel = 3.0\n')
    w = World(sc)
    speeds, track = [], []
    for _ in range(150):
        w.advance(0.1, lambda world: (speeds.append(float(np.linalg.norm(world.obstacles.velocities[0]))),
                                      track.append(world.obstacles.positions[0].copy())))
    track, speeds = np.array(track), np.array(speeds)
    h = 0.1 / 5
    for corner in ([3.0, 0.0], [3.0, 3.0]):  # every waypoint is visited, none skipped
        assert np.linalg.norm(track - corner, axis=1).min() < 0.05
    at_corner = int(np.argmin(np.linalg.norm(track - [3.0, 3.0], axis=1)))
    assert speeds[at_corner] > 0.6  # no braking at an intermediate waypoint
    # It brakes onto the final waypoint (0, 3) at half the bound (1.5 m/s^2; the other half
    # turns the velocity onto the leg): never more than 0.1 mm beyond it (the residue of
    # turning onto the last leg) and at rest on it at the end.
    decel = -np.diff(speeds) / h
    braking = (track[1:, 1] > 2.99) & (track[1:, 0] < 1.0) & (speeds[1:] > 0) & (decel > 0.1)
    assert decel[braking].max() <= 1.5 + 1e-6 and abs(np.median(decel[braking]) - 1.5) < 0.02
    assert (track[:, 0] >= -1e-4).all()
    np.testing.assert_allclose(track[-1], [0.0, 3.0], atol=1e-9)
    assert speeds[-1] == 0.0
    first = np.flatnonzero(np.linalg.norm(track - [3.0, 0.0], axis=1) < 0.2)[0]
    assert first * h < 4.0  # the first corner is reached at cruising speed, not orbited


def test_a_loop_path_goes_round_every_waypoint_lap_after_lap():
    sc = _mover('id = "p"\nposition = [0.0, 0.0]\nproximity = 0.3\nmotion = "waypoints"\n'
                'path = [[2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [0.0, 0.0]]\nloop = true\n'
                'speed = 1.0\nmax_accel = 3.0\n')
    w = World(sc)
    track, speeds = [], []
    for _ in range(200):  # 20 s: two and a half laps of 8 m
        w.advance(0.1, lambda world: (track.append(world.obstacles.positions[0].copy()),
                                      speeds.append(float(np.linalg.norm(world.obstacles.velocities[0])))))
    track = np.array(track)
    for corner in ([2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [0.0, 0.0]):
        near = np.linalg.norm(track - corner, axis=1) < 0.05
        visits = np.count_nonzero(np.diff(near.astype(int)) == 1)
        assert visits >= 2, (corner, visits)  # passed on at least two laps
    assert max(speeds) <= 1.0 + 1e-12 and min(speeds[100:]) > 0.5  # it keeps going


def test_a_loop_smaller_than_a_substep_leaves_its_mover_at_rest_and_never_hangs_the_world():
    def hung(signum, frame):
        raise AssertionError("the world hung on a tiny loop")

    old = signal.signal(signal.SIGALRM, hung)
    signal.alarm(20)
    try:
        for extra in ("max_accel = 2.0\n", ""):  # the curved and the exact waypoint capture
            for path in ("[[0.01, 0.0], [0.0, 0.01]]", "[[0.0, 0.0]]"):
                w = World(_mover('id = "p"\nposition = [0.0, 0.0]\nproximity = 0.3\n'
                                 f'motion = "waypoints"\npath = {path}\nloop = true\nspeed = 1.0\n' + extra))
                for _ in range(5):
                    w.advance(0.1)
                assert np.linalg.norm(w.obstacles.positions[0]) < 0.02
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def test_the_audit_log_keeps_the_first_contacts_and_the_smallest_separations():
    text = "[scenario]\nname = \"pile\"\ndt = 0.5\nepochs = 3\n[world]\nsubsteps = 5\n" + "".join(
        f'[[robots]]\nid = "r{k}"\nposition = [{0.01 * k}, 0.0]\n' for k in range(8))
    core = WorldCore(scenario.loads(text))
    core.step(0, None)  # 28 pairs in contact at each of 5 substeps
    assert core.contacts == 5 * 28
    assert len(core.contact_log) == 5 * 5  # at most five per substep are logged
    for k in range(4):
        core.step(k + 1, None)
    assert len(core.contact_log) == 100  # and at most a hundred in all
    assert set(core.contact_log[0]) == {"t", "a", "b", "distance", "tolerance"}
    assert core.contact_log[0]["tolerance"] == 0.3
    assert core.min_sep["robot_robot"] == pytest.approx(0.01)
    core.world.poses[1, :2] = [0.005, 0.0]
    core.step(5, None)
    assert core.min_sep["robot_robot"] == pytest.approx(0.005)
    core.world.poses[:, 0] = np.arange(8) * 5.0
    core.step(6, None)
    assert core.min_sep["robot_robot"] == pytest.approx(0.005)  # the smallest is kept


# ----------------------------------------------------------- the world trusts physics

@pytest.mark.parametrize("record, problem", [
    ({"lost": 7}, "field 'lost' must be a list of robot ids, got int"),
    ({"lost": ["a", 3]}, "field 'lost' must be a list of robot ids"),
    ({"active": ["a", "zz"]}, "field 'active' names unknown robot(s) 'zz'"),
    ({"hold_covered": "a"}, "field 'hold_covered' must be a list"),
    ({"certified": 1}, "field 'certified' must be a bool, got int"),
    ({"status": "FORGED"}, "field 'status': unknown status 'FORGED'"),
    ({"committed": {"passed": "yes"}}, "field 'committed' must be a map with a boolean 'passed'"),
    ({"committed": []}, "field 'committed'"),
    ({"lambda2": {"proximity": "big"}}, "field 'lambda2'"),
    ({"lambda2": {"proximity": float("inf")}}, "field 'lambda2'"),
    ({"solve_ms": -1.0}, "field 'solve_ms' must be a finite number >= 0"),
    ({"epoch_ms": True}, "field 'epoch_ms'"),
    ({"progress": "stalled"}, "field 'progress' must be a map with a boolean 'stalled'"),
    ({"progress": {"stalled": 1}}, "field 'progress'"),
    # a forged stall account would crash the outcome line at the end of the run
    ({"progress": {"stalled": True, "tight": 5}}, "field 'progress.tight' must be a list of constraint names"),
    ({"progress": {"stalled": True, "tight": "proximity"}}, "field 'progress.tight'"),
    ({"progress": {"stalled": True, "blocking": [3]}}, "field 'progress.blocking' must be a list of maps"),
    ({"waypoint": [1.0]}, "field 'waypoint' must be [x, y] of finite numbers or null"),
    ({"waypoint": [1.0, float("nan")]}, "field 'waypoint'"),
])
def test_a_diagnostics_record_the_world_cannot_act_on_is_named(record, problem):
    from sdpteam.world.core import diagnostics_problem
    assert diagnostics_problem(record, ["a", "b"]).startswith(problem)


def test_a_sound_diagnostics_record_passes():
    from sdpteam.world.core import diagnostics_problem
    rec = {"lost": ["b"], "active": ["a"], "hold_covered": [], "certified": True, "status": "optimal",
           "committed": {"passed": True}, "lambda2": {"proximity": 2.0, "network": None}, "solve_ms": 1.5,
           "epoch_ms": None, "terms": {"anything": "logged only"},
           "progress": {"stalled": True, "since": 2.0, "tight": ["proximity"],
                        "blocking": [{"pair": "a-b", "slack": 0.1}]}, "waypoint": [1.0, -2.0]}
    assert diagnostics_problem(rec, ["a", "b"]) is None
    assert diagnostics_problem({}, ["a"]) is None


def test_the_world_refuses_far_windows_cuts_long_ones_and_counts_clamps():
    core = WorldCore(scenario.loads(CONTACT))  # dt 0.5, lockstep (latency 0)
    dt = core.scenario.dt
    assert core.schedule("a", 3, (0.1, 0.0), 0.0, "command", (0.0, dt), 0.0) is None  # epoch 3 at 0
    assert core.schedule("a", 2**64 - 1, (0.1, 0.0), 0.0, "command", (0.0, dt), 0.0) is None
    assert core.schedule("a", 0, (0.1, 0.0), 0.0, "command", (100.0, 100.5), 0.0) is None  # far ahead
    assert core.refused == {"a": 3}
    win = core.schedule("a", 0, (0.1, 0.0), 0.0, "command", (0.0, 1e6), 0.0)
    assert (win.start, win.end) == (0.0, dt) and core.clamped == {"a": 1}
    win = core.schedule("b", 0, (20.0, 0.0), 0.0, "command", (0.0, dt), 0.0)
    assert win.reason == "limit" and math.hypot(*win.velocity) == pytest.approx(1.0)
    win = core.schedule("b", 0, (1e308, 1e308), 0.0, "command", (0.0, dt), 0.0)
    assert all(math.isfinite(v) for v in win.velocity) and math.hypot(*win.velocity) <= 1.0
    assert core.clamped == {"a": 1, "b": 2}
    assert core.schedule("a", 1, (0.1, 0.0), 0.0, "command", (dt, 2 * dt), 0.0) is not None  # next epoch
    rec = core.step(0, None)
    assert all(math.isfinite(x) for p in rec["robots"] for x in p)
    s = core.summary()
    assert s["refused_windows"] == {"a": 3} and s["clamped_windows"] == {"a": 1, "b": 2}


def test_throttle_logs_a_burst_then_one_per_period_with_the_count_held_back():
    from sdpteam.logs import Throttle, clip
    now = [0.0]
    th = Throttle(burst=2, period=10.0, clock=lambda: now[0])
    assert [th("x") for _ in range(5)] == [0, 0, None, None, None]
    assert th("y") == 0  # per key
    now[0] = 10.0
    assert th("x") == 3 and th("x") is None
    assert clip("a" * 200, 10) == "aaaaaaaaaa... (190 more characters)" and clip("short") == "short"
    with pytest.raises(ValueError):
        Throttle(burst=-1)


def test_the_role_cores_import_neither_transport_nor_codec():
    """world.core, agents.core and coordinator.core are pure (STYLE.md): the protocol
    constants they share come from sdpteam.protocol, not from the msgpack codec."""
    import subprocess
    import sys
    from pathlib import Path
    code = ("import sys, sdpteam.world.core, sdpteam.agents.core, sdpteam.coordinator.core; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('zenoh', 'msgpack')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[1], check=True)
    assert out.stdout.strip() == "[]"


def test_physical_bounds_at_their_edges():
    from sdpteam.limits import BOUNDS, beyond
    bound, _ = BOUNDS["speed"]
    assert beyond(bound, "speed") is None and beyond(-bound, "speed") is None  # at the bound
    assert "beyond the physical bound" in beyond(bound * (1 + 1e-12), "speed")
    assert beyond(math.inf, "speed") is not None  # inf only where allowed
    assert beyond(math.inf, "speed", allow_inf=True) is None
    assert beyond(-math.inf, "speed", allow_inf=True) is not None
    assert beyond(math.nan, "speed", allow_inf=True) is not None
    assert beyond(0.0, "speed", allow_inf=True) is None and beyond(0.5, "speed") is None


def test_the_world_core_observation_is_the_robots_truth_and_its_drive():
    core = WorldCore(scenario.loads(SC))
    core.schedule("a", 0, (0.5, 0.0), 0.0, "command", (0.0, 0.5), 0.0)
    pose, obs, tgs, drive = core.observation(0)
    assert pose == (0.0, 0.0, 0.0) and all(isinstance(v, float) for v in pose)
    assert {o.id for o in obs} == {"still", "patrol"}  # the two within its 3 m sensing radius
    assert tgs == [] or tgs == ()
    assert drive.epoch == 0 and drive.velocity == (0.5, 0.0)
    b_pose, b_obs, _, b_drive = core.observation(1)
    assert b_pose[:2] == (10.0, 0.0) and b_drive is None


def test_the_world_core_refuses_far_windows_and_cuts_long_ones_at_their_edges(caplog):
    """At epoch 0 (t = 0, dt = 0.5 s, no latency): windows of epochs -1 to DIAGNOSTICS_AHEAD
    are taken, starting at most (DIAGNOSTICS_AHEAD + 1) dt ahead; a window longer than dt
    is cut to dt and counted; each kind of refusal is logged for its own robot."""
    from sdpteam.world.core import DIAGNOSTICS_AHEAD as AHEAD
    core = WorldCore(scenario.loads(SC))
    assert core.latency == 0.0
    far = (AHEAD + 1) * 0.5
    ok = lambda epoch, start=0.0, end=0.5, robot="a": core.schedule(
        robot, epoch, (0.1, 0.0), 0.0, "command", (start, end), 0.01)
    assert ok(-1) is not None and ok(AHEAD) is not None
    assert ok(AHEAD, far, far + 0.5) is not None  # starts exactly at the limit
    with caplog.at_level("WARNING", logger="sdpteam.world.core"):
        assert ok(-2, robot="b") is None and ok(AHEAD + 1, robot="b") is None
        assert ok(AHEAD, far + 1e-6, far + 0.5, robot="b") is None
        assert core.refused == {"b": 3}
        exact = ok(1, 0.5, 1.0)  # exactly one epoch long: as sent
        assert exact.end == 1.0 and core.clamped["a"] == 0
        cut = ok(0, 0.0, 0.75, robot="b")
        assert cut.end == 0.5 and core.clamped["b"] == 1
        fast = core.schedule("b", 1, (5.0, 0.0), 0.0, "command", (0.5, 1.0), 0.01)
        assert fast.reason == "limit" and core.clamped["b"] == 2
    text = caplog.text
    assert "refused b's window of epoch -2" in text and "lasts 0.75 s" in text
    assert "asked for 5 m/s" in text


# ----------------------------------------------------------- mutation-testing survivors

TURNING = """
[scenario]
name = "turning"
dt = 0.5
epochs = 4
[world]
substeps = 5
[[robots]]
id = "a"
position = [0.0, 0.0]
heading = 3.0
max_turn_rate = 2.0
fov = { range = 3.0, theta_min = -0.5, theta_max = 0.5 }
[[robots]]
id = "b"
position = [5.0, 0.0]
heading = 0.0
fov = { range = 3.0, theta_min = -0.5, theta_max = 0.5 }
[[targets]]
id = "t"
position = [0.0, 3.0]
motion = "constant"
velocity = [0.4, 0.0]
"""


def test_headings_integrate_the_turn_rate_and_wrap_into_minus_pi_pi():
    w = World(scenario.loads(TURNING))
    # two windows inside one epoch (a late one after an early one): both count
    # (the switch at 0.25 s falls inside the substep [0.2, 0.3): both windows move it there)
    w.schedule(0, window(0, 0.0, 0.25, (0.0, 1.0), 1.0))
    w.schedule(0, window(1, 0.25, 0.5, (0.0, -1.0), 1.4))
    w.advance(0.5)
    want = 3.0 + 1.0 * 0.25 + 1.4 * 0.25  # 3.6 rad, beyond pi: wrapped
    assert w.poses[0, 2] == pytest.approx(want - 2 * math.pi)
    assert -math.pi <= w.poses[0, 2] < math.pi
    np.testing.assert_allclose(w.poses[0, :2], [0.0, 0.25 - 0.25], atol=1e-12)  # +0.25 then -0.25 along y
    w2 = World(scenario.loads(TURNING))
    w2.schedule(0, window(0, 0.0, 0.25, (0.0, 1.0), 1.0))
    w2.schedule(0, window(1, 0.25, 0.5, (0.0, 0.6), 1.4))
    w2.advance(0.5)
    np.testing.assert_allclose(w2.poses[0, :2], [0.0, 0.25 + 0.15])
    assert w.poses[1, 2] == 0.0  # no window: b holds its heading
    # turning back by 1 rad crosses -pi the other way: 3.6 - 1.0 = 2.6 rad
    w.schedule(0, window(2, 0.5, 1.0, (0.0, 0.0), -2.0))
    w.advance(0.5)
    assert w.poses[0, 2] == pytest.approx(2.6)


def test_targets_move_every_substep_and_the_clock_advances():
    w = World(scenario.loads(TURNING))
    w.advance(0.5)
    np.testing.assert_allclose(w.targets.positions[0], [0.2, 3.0])
    assert w.t == pytest.approx(0.5) and w.tick == 1
    w.advance(0.5)
    np.testing.assert_allclose(w.targets.positions[0], [0.4, 3.0])
    assert w.t == pytest.approx(1.0)


def test_the_world_caps_a_motion_at_its_declared_max_speed_in_its_own_direction():
    """A mover whose motion model asks for more than its declared max_speed (the scenario
    refuses such files; the world enforces the bound anyway) moves at max_speed, in the
    direction asked."""
    from sdpteam.scenario import MoverConfig
    from sdpteam.world.sim import Movers
    fast = MoverConfig("f", (0.0, 0.0), motion="constant", velocity=(3.0, 4.0), proximity=0.3,
                       max_speed=1.0, max_accel=math.inf)
    m = Movers((fast,))
    m.start(np.zeros((0, 2)), 0.1)
    np.testing.assert_allclose(m.velocities[0], [0.6, 0.8])
    m.advance(0.1, np.zeros((0, 2)))
    np.testing.assert_allclose(m.positions[0], [0.06, 0.08])


def test_only_adversarial_movers_chase_and_they_chase_when_close():
    from sdpteam.scenario import MoverConfig
    from sdpteam.world.sim import Movers
    patrol = MoverConfig("p", (0.0, 0.0), motion="waypoints", path=((0.0, 5.0),), speed=1.0,
                         proximity=0.3, max_speed=1.0, max_accel=math.inf)
    chaser = MoverConfig("c", (3.0, 0.0), motion="adversarial", speed=0.8, proximity=0.3,
                         max_speed=1.0, max_accel=math.inf)
    m = Movers((patrol, chaser))
    robot = np.array([[3.5, 0.0]])  # 0.5 m from the chaser, 3.5 m from the patrol
    m.start(robot, 0.1)
    np.testing.assert_allclose(m.velocities[0], [0.0, 1.0])  # the patrol keeps to its path
    np.testing.assert_allclose(m.velocities[1], [0.8, 0.0])  # the chaser goes for the robot
    m.advance(0.1, robot)
    np.testing.assert_allclose(m.positions[1], [3.08, 0.0])
    # within one substep's travel it stops on the robot, not past it
    near = np.array([[3.1, 0.0]])
    m.advance(0.1, near)
    np.testing.assert_allclose(m.positions[1], [3.1, 0.0])


def test_the_epoch_record_names_the_diagnostics_epoch_it_carries():
    core = WorldCore(scenario.loads(SC))
    assert core.step(0, {"status": "optimal"})["diagnostics_epoch"] == 0  # no epoch field: its own
    assert core.step(1, {"status": "optimal", "epoch": 7})["diagnostics_epoch"] == 7
    assert core.step(2, None)["diagnostics_epoch"] is None


def test_the_summary_carries_the_outcome_judged_from_ground_truth():
    core = WorldCore(scenario.loads(SC))
    core.step(0, {"status": "optimal", "certified": True})
    s = core.summary()
    assert s["outcome"] == "unfinished" and s["collisions"] == 0  # no goal reached, no contact
    core.contacts = 1
    assert core.summary()["outcome"] == "unsafe"


def test_diagnostics_problems_name_at_most_three_robots_and_forty_characters():
    from sdpteam.world.core import diagnostics_problem
    got = diagnostics_problem({"active": ["w", "x", "y", "z"]}, ["a"])
    assert got == "field 'active' names unknown robot(s) 'w', 'x', 'y'"
    got = diagnostics_problem({"status": "S" * 60}, ["a"])
    assert got == f"field 'status': unknown status {'S' * 40!r}"
    for ms in (0.0, 0.5, 3):
        assert diagnostics_problem({"solve_ms": ms, "epoch_ms": ms}, ["a"]) is None


def test_the_world_core_accepts_windows_up_to_its_latency_allowance_ahead():
    """A window may start as far as (DIAGNOSTICS_AHEAD + 1) epochs plus the latency allowance
    ahead of the world's time, no farther."""
    from sdpteam.world.core import DIAGNOSTICS_AHEAD
    sc = scenario.loads(SC.replace("substeps = 5", "substeps = 5\nlatency = 0.2"))
    core = WorldCore(sc)
    edge = (DIAGNOSTICS_AHEAD + 1) * sc.dt + 0.2
    assert core.schedule("a", 0, (0.0, 0.0), 0.0, "command", (edge - 0.01, edge + 0.3), 0.0) is not None
    assert core.schedule("a", 1, (0.0, 0.0), 0.0, "command", (edge + 0.01, edge + 0.3), 0.0) is None
    assert core.refused["a"] == 1


def test_the_world_core_counts_every_clamp_and_logs_each_robot(caplog):
    import logging
    core = WorldCore(scenario.loads(SC))
    with caplog.at_level(logging.WARNING, logger="sdpteam.world.core"):
        for rid in ("a", "b"):
            core.schedule(rid, 0, (9.0, 0.0), 0.0, "command", (0.0, 0.5), 0.0)  # too fast
            core.schedule(rid, 0, (9.0, 0.0), 0.0, "command", (0.0, 0.5), 0.0)
            core.schedule(rid, 0, (0.0, 0.0), 0.0, "command", (0.0, 2.0), 0.0)  # too long
            core.schedule(rid, 9, (0.0, 0.0), 0.0, "command", (0.0, 0.5), 0.0)  # far epoch
    assert core.clamped == {"a": 3, "b": 3} and core.refused == {"a": 1, "b": 1}
    text = caplog.text
    for rid in ("a", "b"):  # each robot's first of each kind is logged, not hidden by another's
        assert f"world: {rid}'s window of epoch 0 lasts" in text
        assert f"world: {rid}'s window of epoch 0 asked for" in text
        assert f"world: refused {rid}'s window of epoch 9" in text


def test_static_movers_stay_and_adversarial_targets_chase_the_robots():
    from sdpteam.scenario import MoverConfig
    from sdpteam.world.sim import Movers
    still = MoverConfig("s", (1.0, 0.0), proximity=0.3)  # static, a robot right beside it
    m = Movers((still,))
    robot = np.array([[1.5, 0.0]])
    m.start(robot, 0.1)
    m.advance(0.1, robot)
    np.testing.assert_allclose(m.positions[0], [1.0, 0.0])
    assert not m.velocities.any()
    sc = scenario.loads(TURNING.replace('motion = "constant"\nvelocity = [0.4, 0.0]',
                                        'motion = "adversarial"\nspeed = 0.5'))
    w = World(sc)
    w.advance(0.5)  # the target at (0, 3) goes for the nearest robot, a at (0, 0)
    np.testing.assert_allclose(w.targets.positions[0], [0.0, 2.75])


@pytest.mark.parametrize("late_every, warned", [(None, False), (40, False), (10, True), (2, True)])
def test_the_world_says_while_it_runs_when_commands_come_late(caplog, late_every, warned):
    """Once 5 % or more of the windows of the last 20 epochs were late, the world logs it with
    the measured latency and what to change; fewer late windows say nothing."""
    import logging
    core = WorldCore(scenario.loads(CONTACT))
    dt = core.scenario.dt
    with caplog.at_level(logging.WARNING, logger="sdpteam.world.core"):
        for k in range(40):
            reason = "late" if late_every and k % late_every == 0 else "command"
            core.schedule("a", k, (0.0, 0.0), 0.0, reason, (k * dt, (k + 1) * dt), 0.07 if reason == "late" else 0.01)
            core.schedule("b", k, (0.0, 0.0), 0.0, "command", (k * dt, (k + 1) * dt), 0.01)
            core.step(k, None)
    said = [r.getMessage() for r in caplog.records if "were late" in r.getMessage()]
    assert bool(said) is warned
    if warned:
        frac = 100 / (2 * late_every)
        assert said[0].startswith(f"world: {frac:.0f}% of the windows of epochs 0-19 were late")
        assert "against an allowance of" in said[0] and "[world] late_windows" in said[0]
        assert "raise [world] latency" in said[0]


@pytest.mark.parametrize("kinematics", ["holonomic", "unicycle"])
def test_overlapping_windows_never_move_a_robot_at_two_velocities_at_once(kinematics):
    """Windows of three epochs over the same 0.1 s (a forged or malformed schedule) at 1 m/s
    each: the drive runs only the newest epoch's, so the robot moves 0.1 m, not 0.3 m, and
    the executed record says which one ran."""
    from sdpteam import scenario as sc_mod
    extra = ('kinematics = "unicycle"\naxle_offset = 0.5\nmax_turn_rate = 4.0\n'
             if kinematics == "unicycle" else "")
    sc = sc_mod.loads(f"""
[scenario]
name = "overlap"
dt = 0.1
epochs = 3
[robot_defaults]
{extra}max_speed = 1.0
[[robots]]
id = "r0"
position = [0.0, 0.0]
""")
    w = World(sc)
    for epoch, v in ((0, (1.0, 0.0)), (1, (0.0, 1.0)), (2, (1.0, 0.0))):
        w.schedule(0, Window(epoch, 0.0, 0.1, v, 0.0, "command"))
    w.advance(0.1)
    moved = float(np.hypot(*w.poses[0, :2])) if kinematics == "holonomic" else None
    if kinematics == "holonomic":
        assert moved == pytest.approx(0.1) and w.poses[0, 0] == pytest.approx(0.1)
    else:  # the point 0.5 ahead of the axle moved 0.1 m along +x, and only that far
        th = w.poses[0, 2]
        p = w.poses[0, :2] + 0.5 * np.array([np.cos(th), np.sin(th)])
        assert p == pytest.approx([0.6, 0.0])
    assert w.executed(0, 0.0, 0.1) == [(2, "command", pytest.approx(0.1))]
    assert w.drive_at(0, 0.05).epoch == 2
