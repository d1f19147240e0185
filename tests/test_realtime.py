"""Safety in real time and under faults, over real zenoh on 127.0.0.1 (real processes, free
ports, waiting on liveliness or on the run's end, never on fixed sleeps).

Every safety claim is recomputed here from the run directory's ground truth (and the
world's FCL audit count): pairwise distances against the tolerances at every recorded
epoch, and that no epoch with a contact is logged certified.
"""

from __future__ import annotations

import collections
import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sdpteam import classes, inprocess
from sdpteam.scenario import load, loads

from .conftest import pair_distances
from .team import COMPLETED, Team
from sdpteam.protocol import OUTCOMES
from sdpteam.coordinator import validate

from .test_dynamic_world import TIGHT
from .test_integration import read_run, start_tiny_team

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parent.parent


def run(path: Path, out: Path, epochs: int | None = None, timeout: float = 600):
    argv = [sys.executable, "-m", "sdpteam", "run", str(path), "--out", str(out)]
    if epochs:
        argv += ["--epochs", str(epochs)]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
    summary = json.loads((out / "summary.json").read_text())
    # the exit code is the outcome's (reached, unfinished, stalled or unsafe)
    assert r.returncode == OUTCOMES[summary["outcome"]], (summary["outcome"], r.stderr[-3000:])
    header, recs = read_run(out)
    return r.stderr, header, recs, summary


def check_ground_truth(header, recs, summary):
    p_r = np.array([r["proximity"] for r in header["robots"]])
    p_o = np.array([o["proximity"] for o in header["obstacles"]])
    iu = np.triu_indices(len(p_r), 1)
    need = np.maximum(p_r[:, None], p_r[None])[iu]
    D = header.get("dim", 2)  # a pose is (*position, heading)
    for e in recs:
        q = np.array(e["robots"])[:, :D]
        assert (pair_distances(q, q)[iu] >= need - 1e-9).all(), e["k"]
        if len(p_o):
            assert (pair_distances(q, np.array(e["obstacles"])) >= np.maximum(p_r[:, None], p_o[None]) - 1e-9).all()
        if header.get("floor") is not None:
            assert (q[:, 2] >= header["floor"] + p_r / 2 - 1e-9).all(), e["k"]
        assert not (e["contacts"] and e["certified"]), e["k"]
        # the diagnostics of an epoch are its own, never another epoch's
        assert e["diagnostics_epoch"] in (e["k"], None), e["k"]
    assert summary["collisions"] == 0 and summary["wrong_certificates"] == 0
    return float(np.mean([e["certified"] for e in recs]))


def realtime_copy(name: str, tmp: Path) -> Path:
    text = (REPO / "scenarios" / f"{name}.toml").read_text().replace('mode = "lockstep"', 'mode = "realtime"')
    assert 'mode = "realtime"' in text
    path = tmp / f"{name}_rt.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("name, epochs", [("paper_formation", 300), ("paper_tracking", 200)])
def test_paper_scenarios_in_real_time_are_safe_and_certified_like_lockstep(tmp_path, name, epochs):
    # the lockstep reference in process: over zenoh, lockstep does exactly what the in-process
    # loop does (test_integration.test_over_zenoh_in_lockstep_the_team_does_what_the_in_process_loop_does)
    sc = load(REPO / "scenarios" / f"{name}.toml")
    team = inprocess.Team(sc)
    for k in range(epochs):
        team.epoch(k)
    s_ls = team.world.summary()
    lockstep = check_ground_truth(sc.header(), team.world.epochs, s_ls)
    err, h_rt, recs_rt, s_rt = run(realtime_copy(name, tmp_path), tmp_path / "realtime", epochs)
    realtime = check_ground_truth(h_rt, recs_rt, s_rt)
    assert h_rt["mode"] == "realtime" and h_rt["latency"] > 0
    assert realtime >= lockstep - 0.03, (realtime, lockstep)
    assert s_rt["completed"] is True and len(recs_rt) == epochs
    lat = s_rt["latency_s"]
    # how late commands are depends on the machine (this VM's speed drifts 2-3x: command
    # latency median 14 ms in a fast phase, 40 ms in a slow one, 0-28 % of the windows late
    # against the default 50 ms); measured and printed here, not asserted (a benchmark's
    # job). What is asserted holds whatever the lateness: the ground truth above, and
    # every late window covered well enough to stay certified like lockstep.
    print(f"{name} in real time: command latency median {1e3 * lat['median']:.0f} ms, p90 "
          f"{1e3 * lat['p90']:.0f} ms (allowance {1e3 * lat['allowance']:.0f} ms), "
          f"{100 * s_rt['late_fraction']:.1f} % of the windows late, certified {realtime:.3f}")
    assert lat["median"] is not None and lat["median"] > 0
    assert "command latency median" in err and "late window" in err
    if name == "paper_tracking":
        assert s_rt["coverage_fraction"] >= s_ls["coverage_fraction"] - 0.03


def test_chasers_in_real_time(tmp_path):
    path = tmp_path / "chase.toml"
    path.write_text(classes.chase(seed=12, n=8, chasers=3, mode="realtime", epochs=200))
    _, header, recs, summary = run(path, tmp_path / "run")
    assert check_ground_truth(header, recs, summary) >= 0.95
    o = np.array([e["obstacles"] for e in recs])
    q = np.array([e["robots"] for e in recs])[:, :, :2]
    assert np.linalg.norm(q[:, :, None] - o[:, None], axis=3).min() < 2.5  # they did chase


def test_64_robots_in_real_time(tmp_path):
    path = tmp_path / "lattice.toml"
    path.write_text(classes.lattice(side=8, mode="realtime", epochs=60))
    _, header, recs, summary = run(path, tmp_path / "run")
    assert len(header["robots"]) == 64
    certified = check_ground_truth(header, recs, summary)
    # lateness depends on the machine (measured: 0 alone and 5.3 % within the full suite in
    # a fast phase of this VM, 16-30 % in a slow one); printed, not asserted: every late
    # window is still covered (the checks above and the certified fraction)
    print(f"64 robots in real time: {100 * summary['late_fraction']:.1f} % of the windows late, "
          f"certified {certified:.3f}")
    assert certified >= 0.95
    moved = np.linalg.norm(np.array(recs[-1]["robots"])[:, :2] - np.array(recs[0]["robots"])[:, :2], axis=1)
    assert moved.min() > 3.0


def test_a_large_irregular_team_with_crossers_in_real_time(tmp_path):
    """star_24's class in real time: 24 robots in a five-pointed star (8 agent processes)
    meet three crossers. Before the SDD restriction its epochs took 90-150 ms once the
    crossers reached the star and runs had 29-55 contacts. Judged from the ground truth; the
    certified fraction and late windows depend on the machine's phase (measured: 79-100 %),
    printed, not asserted."""
    path = tmp_path / "star.toml"
    path.write_text(classes.irregular(seed=0, n=24, shape="star", mode="realtime", epochs=170))
    _, header, recs, summary = run(path, tmp_path / "run")
    certified = check_ground_truth(header, recs, summary)
    print(f"24-robot star in real time: {100 * summary['late_fraction']:.1f} % of the windows "
          f"late, certified {certified:.3f}")
    crossers = [j for j, o in enumerate(header["obstacles"]) if o.get("motion") == "constant"]
    assert len(crossers) == 3
    o = np.array([e["obstacles"] for e in recs])[:, crossers]
    q = np.array([e["robots"] for e in recs])[:, :, :2]
    assert np.linalg.norm(q[:, :, None] - o[:, None], axis=3).min() < 1.5  # they did meet


def _start_watched(team: Team, scen: Path, sc, out: Path):
    """Start the coordinator, one agent per robot and the world, with a subscriber to the
    diagnostics (a Collector to wait on); returns (collector, subscriber)."""
    from sdpteam import keys
    from sdpteam.messages import Diagnostics
    from .team import Collector
    team.start("coordinator", "coordinator", str(scen))
    for rid in sc.robot_ids:
        team.start(f"agent-{rid}", "agent", str(scen), "--id", rid)
    diags = Collector(Diagnostics)
    sub = team.session.declare_subscriber(keys.diagnostics(), diags)
    team.start("world", "world", str(scen), "--out", str(out), "--no-figures")
    return diags, sub


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_robot_lost_at_tolerance_spacing_over_zenoh(tmp_path, mode):
    """Six robots 0.34 m apart (tolerance 0.3 m) drive together; r1's agent is SIGKILLed
    mid-run. Its drive finishes the window it has and stops; the others drive on around it
    without coming within the tolerance of it, checked from the recorded ground truth."""
    text = TIGHT.format(gx=5.0, gy=0.2).replace("epochs = 60", "epochs = 80")
    text = text.replace("[world]\nsubsteps = 5", f'[world]\nsubsteps = 5\nmode = "{mode}"')
    scen = tmp_path / "tight.toml"
    scen.write_text(text)
    sc = loads(text)
    assert validate(sc).ok and sc.world.mode == mode
    with Team(tmp_path, robots=sc.robot_ids) as team:
        diags, sub = _start_watched(team, scen, sc, tmp_path / "run")
        diags.wait(lambda items: any(m.epoch >= 12 for _, _, m in items), timeout=90)
        team.procs["agent-r1"].kill()
        assert team.wait_exit("agent-r1", 20) == -signal.SIGKILL
        assert team.wait_exit("world", 120) in COMPLETED, team.log("world")
        sub.undeclare()
    header, recs = read_run(tmp_path / "run")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["completed"] is True and summary["lost_robots"] == ["r1"]
    check_ground_truth(header, recs, summary)
    k_lost = next(e["k"] for e in recs if e["applied"][1] == "lost")
    tail = [e["robots"][1] for e in recs[k_lost + 1:]]
    assert all(p == tail[0] for p in tail)  # stopped after its last window
    others = [0, 2, 3, 4, 5]
    moved = np.linalg.norm(np.array(recs[-1]["robots"])[others, :2] - np.array(recs[k_lost]["robots"])[others, :2], axis=1)
    assert moved.min() > 1.0
    close = min(np.linalg.norm(np.array(e["robots"])[others, :2] - np.array(e["robots"])[1, :2], axis=1).min()
                for e in recs[k_lost:])
    assert close < 0.5  # they did pass it at close range


def test_check_names_the_sensing_horizon_rule_robot_obstacle_and_fix(tmp_path):
    text = classes.chase(seed=1, n=4, chasers=2, ratio=0.8).replace("sensing_radius = 6.0", "sensing_radius = 0.5")
    path = tmp_path / "short_sight.toml"
    path.write_text(text.replace("proximity = 0.3", "proximity = 0.2"))
    r = subprocess.run([sys.executable, "-m", "sdpteam", "check", str(path)], capture_output=True, text=True)
    assert r.returncode == 1
    assert "sensing_horizon" in r.stderr and "r00" in r.stderr and "c0" in r.stderr
    assert "max_speed 0.8 m/s" in r.stderr and "Raise sensing_radius to at least 0.58" in r.stderr


def test_forced_contacts_are_counted_logged_and_never_certified(tmp_path):
    """Robots ten times slower than an obstacle aimed at them cannot get away: the FCL audit
    counts the contacts, the world logs them, the epochs they happen in are not logged
    certified, and the controller still took the safest step it had."""
    text = TIGHT.format(gx=0.34, gy=0.17).replace("max_speed = 1.0", "max_speed = 0.1")
    text = text.replace("proximity_gain = 40.0", "proximity_gain = 10.0").replace("0.34", "0.8").replace("0.68", "1.6")
    text += ('[[obstacles]]\nid = "bullet"\nposition = [0.8, -6.0]\nproximity = 0.4\n'
             'motion = "constant"\nvelocity = [0.0, 3.0]\n')
    path = tmp_path / "bullet.toml"
    path.write_text(text)
    assert validate(loads(text)).ok
    _, header, recs, summary = run(path, tmp_path / "run", epochs=40)
    assert summary["collisions"] > 0 and summary["contacts"]
    assert {c["b"] for c in summary["contacts"]} == {"bullet"}
    hit = [e for e in recs if e["contacts"]]
    assert hit and not any(e["certified"] for e in hit)
    assert sum(e["contacts"] for e in recs) == summary["collisions"]
    assert summary["wrong_certificates"] == 0
    assert "FCL contact" in (tmp_path / "run" / "logs" / "world.log").read_text()
    assert {e["status"] for e in hit} <= {"uncertified_step", "uncertified_hold", "recovering"}


def _stall(proc, seconds: float) -> None:
    """A process frozen for ``seconds`` (SIGSTOP, then SIGCONT): a scheduler or GC pause of
    our own making. The sleep is the fault's length, not a wait for readiness."""
    import time

    proc.send_signal(signal.SIGSTOP)
    try:
        time.sleep(seconds)
    finally:
        proc.send_signal(signal.SIGCONT)


def _tight_team(mode: str) -> str:
    text = TIGHT.format(gx=5.0, gy=0.2).replace("epochs = 60", "epochs = 80")
    return text.replace("[world]\nsubsteps = 5", f'[world]\nsubsteps = 5\nmode = "{mode}"')


#: (scenario text by mode, (epoch, process) stalls): chasers closing in on a team 1 m apart,
#: and six robots 0.34 m apart (tolerance 0.3 m) driving together
STALLS = {
    "chase": (lambda mode: classes.chase(seed=12, n=6, chasers=3, mode=mode, epochs=140),
              ((25, "coordinator"), (50, "agent-r01"), (75, "coordinator"), (100, "agent-r03"))),
    "tight": (_tight_team, ((15, "coordinator"), (30, "agent-r1"), (45, "coordinator"), (60, "agent-r3"))),
}


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
@pytest.mark.parametrize("case", sorted(STALLS))
def test_stalled_processes_leave_the_drives_their_contingencies(tmp_path, case, mode):
    """The coordinator, and then one agent, freeze (twice each), while chasers close in, or
    while robots drive at tolerance spacing. In real time the commands of those
    ticks never come or come late, and each drive runs the contingency its last certified
    command left it ('continue' or hold); in lockstep the world waits for them. Judged from
    the world's ground truth: no contact, no pair inside a tolerance, no contact certified;
    and the contingencies did run over zenoh."""
    # a freeze of dt + L + dt/4 makes at least one window late whatever its phase (the ticks
    # observed while it lasts cannot be answered before their windows start), and at most two,
    # which real time covers by default. (1.5 dt did not always: once the epoch took 10 ms,
    # a coordinator frozen just after sending answered the next tick in time.)
    make, stalls = STALLS[case]
    text = make(mode)
    scen = tmp_path / f"{case}.toml"
    scen.write_text(text)
    sc = loads(text)
    assert validate(sc).ok and sc.late_windows == (2 if mode == "realtime" else 0)
    with Team(tmp_path, robots=sc.robot_ids) as team:
        diags, sub = _start_watched(team, scen, sc, tmp_path / "run")
        for at, name in stalls:
            diags.wait(lambda items: any(m.epoch >= at for _, _, m in items), timeout=120)
            _stall(team.procs[name], sc.dt + sc.latency + 0.25 * sc.dt)
        # the run completes; whether the team also got past the chasers in 14 s depends on
        # how late the machine made the commands (CI once: 'stalled since t=3.3 s', 0
        # contacts, 100 % certified): liveness is not this test's subject, safety is
        assert team.wait_exit("world", 180) in COMPLETED + (OUTCOMES["stalled"],), team.log("world")
        sub.undeclare()
    header, recs = read_run(tmp_path / "run")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["completed"] is True and summary["lost_robots"] == []
    check_ground_truth(header, recs, summary)
    applied = [a for e in recs for a in e["applied"]]
    missed = [e for e in recs if e["status"] == "no_diagnostics"]
    if mode == "lockstep":
        assert not missed and "continue" not in applied and summary["late_fraction"] == 0
    else:
        # the stalls cost ticks or made commands late. Running from chasers, the drives
        # continued (before the world took the commands' contingency from the agents, they
        # only ever held); at tolerance spacing the drives held, for a late command ('late')
        # or a tick the coordinator skipped ('none': no command for the window)
        assert missed or summary["late_fraction"] > 0
        if case == "chase":
            assert "continue" in applied
        else:
            assert "late" in applied or "none" in applied, collections.Counter(applied)
        # the certificates cover late_windows (K) windows in a row without a timely command;
        # a robot is uncovered only past them (a slow phase of the machine can add its own
        # late windows to a stall's)
        run = dict.fromkeys(sc.robot_ids, 0)
        for e in recs:
            for rid, how in zip(sc.robot_ids, e["applied"]):
                run[rid] = 0 if how in ("command", "limit") else run[rid] + 1
            for rid in e["uncovered"]:
                assert run[rid] > sc.late_windows, (e["k"], rid, run[rid])
        for e in recs:  # a window the drive continued is certified only where a step covered it
            if "continue" in e["applied"] and e["certified"]:
                assert not e["uncovered"], e["k"]


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_differential_drive_team_does_the_formation_task_over_zenoh(tmp_path, mode):
    """``sdpteam run unicycle_formation``: ten unicycles, the paper's formation task, in
    both modes; checked from the world's poses (tests/test_unicycle.ground_truth)."""
    from .test_unicycle import ground_truth
    text = (REPO / "scenarios" / "unicycle_formation.toml").read_text().replace(
        'mode = "lockstep"', f'mode = "{mode}"')
    assert f'mode = "{mode}"' in text
    path = tmp_path / "unicycles.toml"
    path.write_text(text)
    _, header, recs, summary = run(path, tmp_path / "run")
    assert {r["kinematics"] for r in header["robots"]} == {"unicycle"}
    certified = check_ground_truth(header, recs, summary)
    gap, obs_gap, connected, speed, turn = ground_truth(header, recs)
    assert gap > 0 and obs_gap > 0 and connected
    assert speed <= 1.0 + 1e-4 and turn <= 5.0 + 1e-4
    print(f"unicycle_formation over zenoh ({mode}): certified {certified:.3f}, outcome "
          f"{summary['outcome']}, closest axles {gap:.3f} m beyond their tolerance")
    assert summary["outcome"] == "reached" and len(recs) == 500
    assert certified == 1.0 if mode == "lockstep" else certified >= 0.97


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_3d_team_flies_through_obstacles_at_different_heights_over_zenoh(tmp_path, mode):
    """``sdpteam run flight_3d``: eight robots in space, obstacles at three heights and two
    movers, above a floor, in both modes; checked from the world's poses in 3-D
    (tests/test_three_d.ground_truth)."""
    from .test_three_d import ground_truth
    text = (REPO / "scenarios" / "flight_3d.toml").read_text().replace(
        'mode = "lockstep"', f'mode = "{mode}"')
    assert f'mode = "{mode}"' in text
    path = tmp_path / "flight.toml"
    path.write_text(text)
    _, header, recs, summary = run(path, tmp_path / "run")
    assert header["dim"] == 3 and len(recs[0]["robots"][0]) == 4
    certified = check_ground_truth(header, recs, summary)
    gap, obs_gap, connected, speed = ground_truth(header, recs)
    assert gap > 0 and obs_gap > 0 and connected and speed <= 1.0 + 1e-4
    print(f"flight_3d over zenoh ({mode}): certified {certified:.3f}, outcome {summary['outcome']}, "
          f"closest pair {gap:.3f} m and obstacle {obs_gap:.3f} m beyond their tolerance")
    assert summary["outcome"] == "reached" and len(recs) == 300
    assert certified == 1.0 if mode == "lockstep" else certified >= 0.97
    assert (tmp_path / "run" / "trajectories.png").is_file()


@pytest.mark.parametrize("mode", ["lockstep"])
def test_a_3d_team_keeps_a_ground_target_in_view_over_zenoh(tmp_path, mode):
    """``sdpteam run track_3d``: four aerial robots follow a ground target 2 m above it and
    keep it in their cameras' azimuth and elevation limits; coverage from the world's poses
    (tests/test_three_d._covered_truth). Its real time runs in process
    (tests/test_three_d.py, the latency model exact); over zenoh in real time flight_3d
    covers the 3-D transport path (the suite's serial part is kept short)."""
    from .test_three_d import _covered_truth
    text = (REPO / "scenarios" / "track_3d.toml").read_text().replace('mode = "lockstep"', f'mode = "{mode}"')
    assert f'mode = "{mode}"' in text
    path = tmp_path / "track.toml"
    path.write_text(text)
    _, header, recs, summary = run(path, tmp_path / "run")
    certified = check_ground_truth(header, recs, summary)
    covered = _covered_truth(header, recs)
    print(f"track_3d over zenoh ({mode}): certified {certified:.3f}, covered {covered:.3f}, "
          f"outcome {summary['outcome']}")
    assert summary["outcome"] == "reached" and len(recs) == 150 and covered >= 0.95
    assert certified == 1.0 if mode == "lockstep" else certified >= 0.97
