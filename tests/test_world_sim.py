import numpy as np

from agents.core import AgentCore
from sdpteam import scenario
from world.sim import World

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


def test_motions_and_robot_integration():
    w = World(scenario.loads(SC))
    w.apply(0, (1.0, 0.0), 0.0)
    w.advance(0.5)
    ob = dict(zip(w.obstacles.ids, w.obstacles.positions))
    np.testing.assert_allclose(w.poses[0, :2], [0.5, 0.0])
    np.testing.assert_allclose(ob["still"], [2.0, 0.0])
    np.testing.assert_allclose(ob["drift"], [0.5, 5.0])
    np.testing.assert_allclose(ob["patrol"], [0.5, -2.0])
    # the chaser heads for the nearest robot, b at (10, 0)
    np.testing.assert_allclose(ob["chaser"], [10.0, 3.75])
    for _ in range(3):
        w.advance(0.5)  # patrol: reaches (1, -2) at t = 1, then loops back toward (0, -2)
    np.testing.assert_allclose(dict(zip(w.obstacles.ids, w.obstacles.positions))["patrol"], [0.0, -2.0], atol=1e-9)
    assert abs(w.t - 2.0) < 1e-12


def test_sensing_is_relative_and_within_radius():
    w = World(scenario.loads(SC))
    obs, tgs = w.sense(0)  # a at origin with radius 3: still (2 m) and patrol (2 m)
    got = {s.id: s for s in obs}
    assert set(got) == {"still", "patrol"} and tgs == []
    assert got["still"].position == (2.0, 0.0) and got["still"].proximity == 0.3
    obs_b, _ = w.sense(1)
    by_id = {s.id: s for s in obs_b}  # b at (10, 0), default radius 10 m
    assert set(by_id) == {"still", "chaser"}
    assert by_id["chaser"].velocity[1] < 0  # velocity estimate: toward b


def test_agent_core_limits_watchdog_and_order():
    a = AgentCore("r0", max_speed=1.0, max_turn_rate=0.1, watchdog=0.5)
    assert a.applied(0.0).reason == "idle"
    assert a.on_command("r0", 0, 5, (3.0, 4.0), 1.0, now=0.0) == "accepted"
    ap = a.applied(0.1)
    np.testing.assert_allclose(ap.velocity, (0.6, 0.8))
    assert ap.turn_rate == 0.1 and ap.reason == "limit"
    assert a.on_command("r0", 0, 5, (0.1, 0.0), 0.0, now=0.2) == "stale"
    assert a.on_command("r0", 1, 4, (0.1, 0.0), 0.0, now=0.2) == "stale"
    assert a.on_command("r1", 2, 9, (0.1, 0.0), 0.0, now=0.2) == "wrong_robot"
    assert a.on_command("r0", 2, 6, (float("nan"), 0.0), 0.0, now=0.2) == "invalid"
    assert a.applied(0.4).reason == "limit"
    stopped = a.applied(0.51)
    assert stopped.reason == "watchdog" and stopped.velocity == (0.0, 0.0)
    assert a.dropped == {"stale": 2, "wrong_robot": 1, "invalid": 1}
