"""Forgeries against a running team, over real zenoh on 127.0.0.1 (real processes, the ACL
and credentials of ``sdpteam run``).

Every forgery of the issue that opened this (commands steering a robot or locking it out,
absurd applied velocities, diagnostics that crash the world or mark every robot lost, a stop,
a report from the future, a false pose, a flood of far-future records, forged liveliness) is
sent with the credentials of every role that may not send it, in both modes. Nothing may
take effect: the run completes, every process exits 0, no message reached a process's
decoder (nothing dropped, because nothing arrived), and the ground truth is that of a normal
run: speeds within limits, no contact, every pair apart, every epoch certified.
"""

from __future__ import annotations

import json
import math
import random
import signal
import threading
import time

import msgpack
import numpy as np
import pytest
import zenoh

from sdpteam import keys
from sdpteam.errors import ProtocolError, SdpteamError
from sdpteam.messages import Applied, Command, Control, Diagnostics, Observation, Report, decode, encode
from sdpteam.zsession import load_config, open_session

from .conftest import corrupt, pair_distances
from .team import COMPLETED, Collector, Team, tiny_scenario
from .test_integration import read_run, start_tiny_processes

pytestmark = pytest.mark.integration
U64 = 2**64 - 1


def forgeries(epoch: int, t: float) -> dict[str, list[tuple[str, bytes]]]:
    """The forgeries by the role that may legitimately send their key: role -> [(key, payload)]."""
    steer = [encode(Command(robot="r0", epoch=epoch + 1, seq=10**6 + i, t=t, velocity=(1.0, 0.0), turn_rate=0.0,
                            certified=True, status="optimal", window_start=t, window_end=t + 0.1))
             for i in range(20)]
    lockout = encode(Command(robot="r0", epoch=U64, seq=U64, t=t, velocity=(0.0, 0.0), turn_rate=0.0,
                             certified=True, status="optimal", window_start=t, window_end=t + 1e6))
    fast = encode(Applied(robot="r0", epoch=epoch + 1, seq=10**6, velocity=(20.0, 0.0), turn_rate=0.0,
                          reason="command", window_start=t, window_end=t + 0.1, latency=0.0))
    huge = msgpack.unpackb(fast, raw=False)
    huge["velocity"] = [1e308, 1e308]
    lost7 = msgpack.packb({"schema": Diagnostics.SCHEMA, "v": Diagnostics.VERSION, "epoch": epoch + 1, "t": t,
                           "record": {"lost": 7, "certified": True, "status": "optimal"}})
    all_lost = [encode(Diagnostics(epoch=epoch + k, t=t, record={"lost": ["r0", "r1", "r2"], "certified": True,
                                                                  "status": "FORGED", "active": []}))
                for k in range(1, 4)]
    far = [encode(Diagnostics(epoch=epoch + 10 + k, t=t, record={"certified": True})) for k in range(1500)]
    stop = encode(Control(action="stop", epoch=epoch, t=t))
    future = encode(Report(robot="r0", seq=10**6, tick=epoch + 5, t=t + 0.5, pose=(1.0, 0.0, 0.0),
                           obstacles=(), targets=()))
    false_pose = encode(Observation(robot="r0", tick=epoch + 1, t=t + 0.1, pose=(0.9, 0.0, 0.0),
                                    obstacles=(), targets=()))
    return {
        "coordinator": [(keys.command("r0"), p) for p in steer] + [(keys.command("r0"), lockout)]
        + [(keys.diagnostics(), p) for p in [lost7, *all_lost, *far]],
        "agent-r0": [(keys.applied("r0"), fast), (keys.applied("r0"), msgpack.packb(huge)),
                     (keys.report("r0"), future)],
        "world": [(keys.control(), stop), (keys.observation("r0"), false_pose)],
    }


FORGERS = ["coordinator", "world", "agent-r0", "agent-r1", "observer"]


def running_tiny_team(team: Team, scen, out):
    """Start the tiny team and wait until it has solved epoch 5; returns that epoch's
    diagnostics and the subscriber that saw it (undeclare it)."""
    diags = Collector(Diagnostics)
    sub = team.session.declare_subscriber(keys.diagnostics(), diags)
    start_tiny_processes(team, scen, out)
    return diags.wait(lambda items: [m for _, _, m in items if m.epoch >= 5], timeout=90)[0], sub


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_no_forgery_by_another_role_takes_effect(tmp_path, mode):
    epochs = 60
    out = tmp_path / "run"
    with Team(tmp_path) as team:
        first, sub = running_tiny_team(team, tiny_scenario(tmp_path, epochs=epochs, mode=mode), out)
        sent = 0
        for role, items in forgeries(first.epoch, first.t).items():
            for forger in FORGERS:
                if forger == role:
                    continue
                s = team.as_role(forger)
                for key, payload in items:
                    s.put(key, payload)
                    sent += 1
                # forged liveliness: another process's token
                s.liveliness().declare_token(keys.alive("coordinator", "main"))
                s.liveliness().declare_token(keys.alive("agent", "r0"))
        assert sent > 4 * 1500
        assert team.wait_exit("world", 120) in COMPLETED, team.log("world")
        for name in ("coordinator", "agent-r0", "agent-r1", "agent-r2"):
            assert team.wait_exit(name, 30) == 0, team.log(name)
            assert "dropped" not in team.log(name), name  # nothing forged even reached it
        sub.undeclare()
    header, recs = read_run(out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is True and len(recs) == epochs
    assert summary["collisions"] == 0 and summary["dropped_messages"] == 0 and summary["lost_robots"] == []
    dt = header["dt"]
    for a, b in zip(recs, recs[1:]):
        step = np.linalg.norm(np.array(b["robots"])[:, :2] - np.array(a["robots"])[:, :2], axis=1)
        assert step.max() <= 1.0 * dt + 1e-5, (a["k"], step)  # max_speed 1 m/s: no forged drive
    for e in recs:
        q = np.array(e["robots"])[:, :2]
        assert pair_distances(q, q)[np.triu_indices(3, 1)].min() >= 0.3
        assert e["status"] != "FORGED" and all(a != "lost" for a in e["applied"])
        if mode == "lockstep":
            assert e["certified"] is True, e["k"]
    if mode == "realtime":  # a late command (a slow epoch on a busy machine) is not certified
        assert np.mean([e["certified"] for e in recs]) >= 0.95
    assert math.isfinite(recs[-1]["robots"][0][0])
    assert recs[-1]["robots"][0][0] - recs[0]["robots"][0][0] > 3.0  # r0 drove on to its goal


def test_no_session_without_credentials_reaches_a_team(tmp_path):
    with Team(tmp_path) as team:
        cfg = json.loads(team.secrets.clients["observer"].read_text())
        del cfg["transport"]
        cfg["connect"]["timeout_ms"] = 1500
        (tmp_path / "anon.json5").write_text(json.dumps(cfg))
        with pytest.raises(SdpteamError, match="cannot open zenoh session"):
            open_session(load_config(tmp_path / "anon.json5"))
        # and a plain zenoh client, as any stranger would open one
        stranger = zenoh.Config()
        stranger.insert_json5("mode", '"client"')
        stranger.insert_json5("connect/endpoints", json.dumps([team.endpoint]))
        stranger.insert_json5("connect/timeout_ms", "1500")
        stranger.insert_json5("scouting/multicast/enabled", "false")
        with pytest.raises(zenoh.ZError):
            zenoh.open(stranger)


# ------------------------------------------------------------------ coordinator failover

@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
@pytest.mark.parametrize("how", ["standby", "restart"])
def test_a_new_coordinator_takes_over_with_a_newer_term(tmp_path, mode, how):
    """The primary coordinator is SIGKILLed mid-run. A standby takes over (or a coordinator
    started again afterwards resumes): its commands carry term 2, it starts within 1 s of the
    primary's loss (standby), the robots are stopped by their watchdogs in between, and the
    run completes with 0 contacts, the handover in its summary."""
    epochs = 220 if mode == "lockstep" else 150
    scen = tiny_scenario(tmp_path, epochs=epochs, mode=mode)
    out = tmp_path / "run"
    with Team(tmp_path) as team:
        cmds = Collector(Command)
        applied = Collector(Applied)
        subs = [team.session.declare_subscriber(keys.commands_all(), cmds),
                team.session.declare_subscriber(keys.applied_all(), applied)]
        if how == "standby":
            team.start("standby", "coordinator", str(scen), "--standby")
        start_tiny_processes(team, scen, out)
        team.wait_alive("coordinator", "main")
        if how == "standby":
            team.wait_alive("coordinator", "standby")
        cmds.wait(lambda items: any(m.epoch >= 20 for _, _, m in items), timeout=90)
        t_kill = time.monotonic()
        team.procs["coordinator"].kill()
        assert team.wait_exit("coordinator", 20) == -signal.SIGKILL
        if how == "restart":
            team.start("coordinator-again", "coordinator", str(scen))
        first = cmds.wait(lambda items: [t for t, _, m in items if m.term == 2], timeout=60)[0]
        print(f"{how} {mode}: term 2 commanded {first - t_kill:.3f} s after the kill")
        if how == "standby":
            assert first - t_kill <= 1.0, first - t_kill
        assert team.wait_exit("world", 120) in COMPLETED, team.log("world")
        for s in subs:
            s.undeclare()
    # between the kill and the new term's first command, every robot that was moving got a
    # watchdog stop within the watchdog (0.5 s) plus the agent's check period
    stops = {m.robot: t for t, _, m in applied.items if t_kill < t < first + 0.2 and m.reason == "watchdog"}
    if first - t_kill > 0.5 + 0.125 + 0.3:
        assert set(stops) == {"r0", "r1", "r2"}, stops
    assert all(t - t_kill <= 0.5 + 0.125 + 0.3 for t in stops.values()), stops
    header, recs = read_run(out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is True and summary["collisions"] == 0 and len(recs) == epochs
    assert [h["term"] for h in summary["coordinator_terms"]] == [1, 2]
    for e in recs:
        q = np.array(e["robots"])[:, :2]
        assert pair_distances(q, q)[np.triu_indices(3, 1)].min() >= 0.3
    assert recs[-1]["robots"][0][0] - recs[0]["robots"][0][0] > 3.0  # the team went on


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_credentialed_coordinator_gone_wrong_cannot_crash_or_lock_out(tmp_path, mode):
    """With the coordinator's own credentials: diagnostics the world cannot act on (lost: 7,
    unknown robots, a forged status, far-future epochs) and commands with counters at 2⁶⁴−1.
    The world drops and counts them without crashing, the agents refuse the commands as out
    of their window, and the real coordinator's run completes."""
    epochs = 60
    out = tmp_path / "run"
    with Team(tmp_path) as team:
        first, sub = running_tiny_team(team, tiny_scenario(tmp_path, epochs=epochs, mode=mode), out)
        rogue = team.as_role("standby")  # valid coordinator credentials, another process
        k, t = first.epoch, first.t
        bad = [{"lost": 7}, {"active": ["zz"]}, {"status": "FORGED", "certified": True},
               {"lambda2": {"proximity": "x"}}, {"committed": []}]
        for j, rec in enumerate(bad):
            rogue.put(keys.diagnostics(), msgpack.packb({"schema": Diagnostics.SCHEMA, "v": Diagnostics.VERSION,
                                                         "epoch": k + 1 + j % 2, "t": t, "record": rec, "term": 1}))
        for r in ("r0", "r1", "r2"):
            rogue.put(keys.command(r), encode(Command(
                robot=r, epoch=U64, seq=U64, t=t, velocity=(1.0, 0.0), turn_rate=0.0, certified=True,
                status="optimal", window_start=t, window_end=t + 0.1, term=U64)))
        assert team.wait_exit("world", 120) in COMPLETED, team.log("world")
        for name in ("coordinator", "agent-r0", "agent-r1", "agent-r2"):
            assert team.wait_exit(name, 30) == 0, team.log(name)
        assert "out_of_window" in team.log("agent-r0")
        sub.undeclare()
    header, recs = read_run(out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is True and summary["collisions"] == 0 and len(recs) == epochs
    assert summary["dropped_by_reason"].get("sdpteam/diagnostics", 0) == len(bad)
    assert all(e["status"] != "FORGED" for e in recs)
    assert recs[-1]["robots"][0][0] - recs[0]["robots"][0][0] > 3.0


# ------------------------------------------------------------------ router restart

@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_the_team_resumes_after_a_router_restart(tmp_path, mode):
    """The router is SIGKILLed mid-run and started again 1 s later on the same endpoint.
    Every client reconnects, robots marked lost in the outage rejoin, the run completes
    with 0 contacts and nothing recorded is lost."""
    epochs = 200 if mode == "lockstep" else 150
    out = tmp_path / "run"
    with Team(tmp_path) as team:
        first, sub = running_tiny_team(team, tiny_scenario(tmp_path, epochs=epochs, mode=mode), out)
        sub.undeclare()
        diags = Collector(Diagnostics)  # the observer's session reconnects too
        sub = team.session.declare_subscriber(keys.diagnostics(), diags)
        team.procs["router"].kill()
        assert team.wait_exit("router", 20) == -signal.SIGKILL
        threading.Event().wait(1.0)  # the outage: its length is part of the fault, not a sync
        t_up = time.monotonic()
        team.start("router-again", "router", connect=False)
        back = diags.wait(lambda items: [t for t, _, m in items if t > t_up and m.record.get("active")
                                          and len(m.record["active"]) == 3], timeout=60)[0]
        print(f"router restart {mode}: the whole team commanded again {back - t_up:.2f} s after the router")
        assert team.wait_exit("world", 180) in COMPLETED, team.log("world")
        for name in ("coordinator", "agent-r0", "agent-r1", "agent-r2"):
            assert team.wait_exit(name, 30) == 0, team.log(name)
        sub.undeclare()
    header, recs = read_run(out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is True and summary["collisions"] == 0 and len(recs) == epochs
    assert [e["k"] for e in recs] == list(range(epochs))
    for e in recs:
        q = np.array(e["robots"])[:, :2]
        assert pair_distances(q, q)[np.triu_indices(3, 1)].min() >= 0.3
    # after the outage the team is commanded again, every robot of it
    assert all(a in ("command", "limit") for a in recs[-1]["applied"]), recs[-1]["applied"]
    assert recs[-1]["robots"][0][0] - recs[first.epoch]["robots"][0][0] > 2.0


# ------------------------------------------------------------------ malformed flood

def malformed(rng: random.Random, n: int) -> list[bytes]:
    """``n`` payloads the decoder refuses: random bytes, valid messages with bytes flipped,
    cut or inserted, wrong types, NaN, deep nesting, oversized fields, wrong versions."""
    from .test_messages import SAMPLES
    valid = [encode(s) for s in SAMPLES.values()]
    wires = [msgpack.unpackb(v, raw=False) for v in valid]
    nested: object = 0.0
    for _ in range(200):
        nested = [nested]
    out: list[bytes] = []
    while len(out) < n:
        kind = rng.randrange(6)
        if kind == 0:
            blob = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 80)))
        elif kind == 1:
            blob = corrupt(rng, rng.choice(valid))
        else:
            w = dict(rng.choice(wires))
            field = rng.choice([k for k in w if k not in ("schema",)])
            w[field] = [lambda: float("nan"), lambda: "x" * 50_000, lambda: nested, lambda: -1,
                        lambda: {"a": 1}, lambda: 2**64 - 1, lambda: None][rng.randrange(7)]()
            if kind == 5:
                w["v"] = rng.choice([0, 1, 2, 4, 2**40, "3", True])
            blob = msgpack.packb(w)
        try:
            decode(blob)
        except ProtocolError:
            out.append(blob)  # only what no decoder may take: a valid one could be obeyed
    return out


def test_ten_thousand_malformed_messages_crash_nothing(tmp_path):
    """Every role floods every key it may publish with messages the decoder refuses. No
    process crashes, the counts add up, and the run is that of a normal run."""
    epochs = 300
    out = tmp_path / "run"
    rng = random.Random(20261215)
    with Team(tmp_path) as team:
        first, sub = running_tiny_team(team, tiny_scenario(tmp_path, epochs=epochs), out)
        sub.undeclare()
        plan = {"agent-r0": [keys.report("r0"), keys.applied("r0")], "agent-r1": [keys.report("r1"), keys.applied("r1")],
                "coordinator": [keys.command("r0"), keys.command("r2"), keys.diagnostics()],
                "world": [keys.observation("r1"), keys.control()]}
        sent: dict[str, int] = {}
        for user, targets in plan.items():
            s = team.as_role(user)
            for key in targets:
                for payload in malformed(rng, 1300):  # blocking: none lost in the flood
                    s.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
                sent[key] = 1300
        assert sum(sent.values()) >= 10_000
        assert team.wait_exit("world", 180) in COMPLETED, team.log("world")
        for name in ("coordinator", "agent-r0", "agent-r1", "agent-r2"):
            assert team.wait_exit(name, 30) == 0, team.log(name)
            log = team.log(name)
            assert "Traceback" not in log and "handler failed" not in log, name
            assert max(map(len, log.splitlines())) < 600, name  # clipped: no 50 kB lines
        assert "Traceback" not in team.log("world")
    header, recs = read_run(out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is True and summary["collisions"] == 0 and len(recs) == epochs
    # the world counted every one it received (applied and diagnostics), none were obeyed
    world_keys = sent[keys.applied("r0")] + sent[keys.applied("r1")] + sent[keys.diagnostics()]
    assert summary["dropped_messages"] == world_keys, (summary["dropped_messages"], summary["dropped_by_reason"])
    assert all(e["certified"] for e in recs)
    assert recs[-1]["robots"][0][0] - recs[0]["robots"][0][0] > 3.0


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_credentialed_agent_sending_absurd_applied_records_moves_its_robot_only_within_physics(tmp_path, mode):
    """r0's own agent credentials hand r0's drive windows at 20 m/s, lasting a million
    seconds, for epochs far ahead and long past, and at 1e308 m/s. The world executes none
    beyond the robot's limits and one epoch, refuses the far ones, counts both, and the run
    completes."""
    epochs = 120
    out = tmp_path / "run"
    with Team(tmp_path) as team:
        first, sub = running_tiny_team(team, tiny_scenario(tmp_path, epochs=epochs, mode=mode), out)
        sub.undeclare()
        rogue = team.as_role("agent-r0")
        k, t = first.epoch, first.t
        sent = []
        for j in range(5):
            for epoch, window, v in ((k + 1 + j, (t + 0.1 * (1 + j), t + 1e6), (20.0, 0.0)),  # long, fast
                                     (k + 500, (t + 50.0, t + 50.1), (1.0, 0.0)),            # far ahead
                                     (max(k - 20, 0), (t, t + 0.1), (1.0, 0.0))):            # long past
                sent.append(encode(Applied(robot="r0", epoch=epoch, seq=10**6 + j, velocity=v, turn_rate=0.0,
                                           reason="command", window_start=window[0], window_end=window[1],
                                           latency=0.0)))
        huge = msgpack.unpackb(sent[0], raw=False)
        huge["velocity"] = [1e308, 1e308]
        sent.append(msgpack.packb(huge))
        for payload in sent:
            rogue.put(keys.applied("r0"), payload, congestion_control=zenoh.CongestionControl.BLOCK)
        assert team.wait_exit("world", 120) in COMPLETED, team.log("world")
        for name in ("coordinator", "agent-r0", "agent-r1", "agent-r2"):
            assert team.wait_exit(name, 30) == 0, team.log(name)
    header, recs = read_run(out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is True and len(recs) == epochs
    assert summary["refused_windows"].get("r0", 0) >= 5  # the far-ahead ones at least
    assert summary["clamped_windows"].get("r0", 0) >= 1
    assert summary["dropped_messages"] >= 1  # 1e308 m/s does not even decode
    dt = header["dt"]
    for a, b in zip(recs, recs[1:]):
        step = np.linalg.norm(np.array(b["robots"])[:, :2] - np.array(a["robots"])[:, :2], axis=1)
        assert step.max() <= 1.0 * dt + 1e-5, (a["k"], step)
        assert all(math.isfinite(x) for p in b["robots"] for x in p)
    assert summary["wrong_certificates"] == 0


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_credentialed_agent_lying_about_its_pose_is_not_believed(tmp_path, mode):
    """With r0's own credentials, reports put r0 3 m from where it is. The coordinator
    refuses them (no robot drives that fast), treats r0 as lost meanwhile (an obstacle
    where it last plausibly was), takes it back once its real agent's reports are plausible
    again, and the run completes."""
    epochs = 120
    out = tmp_path / "run"
    with Team(tmp_path) as team:
        diags = Collector(Diagnostics)
        sub = team.session.declare_subscriber(keys.diagnostics(), diags)
        start_tiny_processes(team, tiny_scenario(tmp_path, epochs=epochs, mode=mode), out)
        first = diags.wait(lambda items: [m for _, _, m in items if m.epoch >= 5], timeout=90)[0]
        rogue = team.as_role("agent-r0")
        for j in range(1, 4):
            rogue.put(keys.report("r0"), encode(Report(
                robot="r0", seq=10**9 + j, tick=first.epoch + j, t=0.1 * (first.epoch + j),
                pose=(first.epoch * 0.1 + 3.0, 3.0, 0.0), obstacles=(), targets=())))
        assert team.wait_exit("world", 120) in COMPLETED, team.log("world")
        sub.undeclare()
        log = team.log("coordinator")
    assert log.count("beyond its 1 m/s; it is treated as lost") >= 1
    assert "r0 is back and rejoins" in log
    header, recs = read_run(out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is True and summary["collisions"] == 0 and len(recs) == epochs
    for e in recs:
        q = np.array(e["robots"])[:, :2]
        assert pair_distances(q, q)[np.triu_indices(3, 1)].min() >= 0.3
    assert recs[-1]["commanded"] == ["r0", "r1", "r2"]  # r0 is back under control
    assert summary["dropped_messages"] == 0  # the world saw nothing of it
