"""``sdpteam run``: the embedded default. The whole team as separate OS processes on localhost.

Starts a router (a Python zenoh session in router mode) on a free port of 127.0.0.1, then the
coordinator, the agents and the world as clients, shows progress from the run directory, and
stops every process it started when the world is done (or on Ctrl-C).
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from .scenario import load
from .security import SecretFiles, agent_user, write_secrets
from .zsession import free_port

log = logging.getLogger(__name__)


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "sdpteam", *args]


# Every process of a team shares the machine's cores: BLAS thread pools in each of them
# would oversubscribe it and delay commands past their windows (measured: 64 robots in real
# time had 151 late windows of 6400 with the default pools, none with one thread each).
SINGLE_THREADED = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def child_env() -> dict[str, str]:
    """The environment of a team's processes: this one's, with one BLAS thread per process
    unless the user chose otherwise."""
    env = dict(os.environ)
    for k, v in SINGLE_THREADED.items():
        env.setdefault(k, v)
    return env


def default_agents_per_process(n: int) -> int:
    """One robot per process for small teams; beyond 20 robots, at most ~8 agent processes."""
    return 1 if n <= 20 else math.ceil(n / 8)


def agent_groups(robot_ids, agents_per_process: int) -> dict[str, list[str]]:
    """Agent process name -> the robots it hosts: ``r0`` for one robot, ``r0..r7`` for several."""
    ids = list(robot_ids)
    groups = {}
    for g in range(0, len(ids), agents_per_process):
        group = ids[g:g + agents_per_process]
        groups[group[0] if len(group) == 1 else f"{group[0]}..{group[-1]}"] = group
    return groups


def team_commands(scenario_path: str, out: str, endpoint: str, robot_ids, epochs: int | None,
                  agents_per_process: int, secrets: SecretFiles | None = None) -> dict[str, list[str]]:
    """The command line of every process of a team (name -> argv); with ``secrets``, each
    process opens its own configuration (credentials) and the router the ACL."""
    def conn(user: str) -> list[str]:
        return ["--connect", endpoint] + (["--config", str(secrets.clients[user])] if secrets else [])

    router = _cmd("router", "--listen", endpoint) + (["--config", str(secrets.router)] if secrets else [])
    cmds = {"router": router, "coordinator": _cmd("coordinator", scenario_path, *conn("coordinator"))}
    for name, group in agent_groups(robot_ids, agents_per_process).items():
        cmds[f"agent-{name}"] = _cmd("agent", scenario_path, *[a for r in group for a in ("--id", r)],
                                     *conn(agent_user(name)))
    world = _cmd("world", scenario_path, "--out", out, *conn("world"))
    if epochs:
        world += ["--epochs", str(epochs)]
    cmds["world"] = world
    return cmds


def stop_processes(procs: dict[str, subprocess.Popen], grace: float = 10.0) -> None:
    """SIGTERM every process still running (by its PID), then SIGKILL after ``grace`` s."""
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace
    for name, p in procs.items():
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("run: %s (pid %d) ignored SIGTERM; killing it", name, p.pid)
            p.kill()
            p.wait()


def progress_line(done: int, total: int, wall_s: float) -> str:
    """``epoch 120/300 (40%), 45.1 epochs/s, 4 s left``: the rate over the run so far."""
    pct = 100 * done // max(total, 1)
    line = f"epoch {done}/{total} ({pct}%)"
    if done > 0 and wall_s > 0:
        rate = done / wall_s
        left = (total - done) / rate
        line += f", {rate:.1f} epochs/s, {_duration(left)} left"
    return line


def _duration(s: float) -> str:
    s = max(0.0, s)
    if s < 10:
        return f"{s:.1f} s"
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{int(s // 60)} min {int(s % 60):02d} s"
    return f"{int(s // 3600)} h {int(s % 3600 // 60):02d} min"


def _progress(out: Path, total: int, stop: threading.Event) -> None:
    """Show the world's own counter (world.record.read_progress) twice a second on a
    terminal, with the rate and the time left; one line per 10 % when not a terminal."""
    from sdpteam.world.record import read_progress
    tty = sys.stderr.isatty()
    last, last_decile = -1, -1
    while True:
        stopped = stop.wait(0.5)
        p = read_progress(out)  # once more after the stop: the count the run ended with
        if p is None:
            if stopped:
                break
            continue
        done, wall = p["done"], float(p.get("wall_s") or 0.0)
        if tty and done != last:
            print(f"\r  {progress_line(done, total, wall)}   ", end="", file=sys.stderr, flush=True)
        elif not tty and done * 10 // max(total, 1) > last_decile:
            last_decile = done * 10 // max(total, 1)
            print(f"  {progress_line(done, total, wall)}", file=sys.stderr, flush=True)
        last = done
        if stopped:
            break
    if tty and last >= 0:
        print(file=sys.stderr)


def _num(v: float, unit: str = "", digits: int = 3) -> str:
    """A summary number with its unit."""
    return f"{v:.{digits}f}{(' ' + unit) if unit else ''}"


def summary_line(s: dict) -> str:
    """The run's summary line: the outcome first, then wall and simulated time, contacts,
    certificates and the goal terms, with units ("n/a" where the run has none)."""
    from sdpteam.world.record import stall_detail
    pct = lambda f: "n/a" if f is None else f"{100 * f:.1f} %"  # noqa: E731
    wall = s.get("wall_s")
    parts = [f"{s.get('epochs')} epochs" + (f" in {_duration(wall)}" if wall is not None else ""),
             f"{s['collisions']} FCL contact(s)",
             f"certified {pct(s.get('certified_fraction'))}"
             + (f" (of {s['epochs'] - s['unplanned_epochs']} epochs with a plan; "
                f"{s['unplanned_epochs']} without)" if s.get("unplanned_epochs") else "")
             + uncertified_detail(s),
             f"range graph connected {pct(s.get('range_connected_fraction'))}"]
    if s.get("goal_error") is not None:
        parts.append(f"goal error {_num(s['goal_error'], 'm')}")
    if s.get("shape_error") is not None:
        parts.append(f"shape error {_num(s['shape_error'])}")
    if s.get("coverage_fraction") is not None:
        parts.append(f"targets covered {pct(s['coverage_fraction'])}")
    if s.get("lost_robots"):
        parts.append(f"lost robots {', '.join(s['lost_robots'])}")
    outcome = s.get("outcome")
    return (f"{outcome}" + (f" ({stall_detail(s)})" if s.get("stalled") else "") + ": "
            + ", ".join(parts) + _timing(s))


def uncertified_detail(s: dict) -> str:
    """The causes of a run's uncertified epochs, in words (empty without any): " (not
    certified: 7 coverage only, 1 execution)" (sdpteam.world.record.UNCERTIFIED_CAUSES)."""
    causes = s.get("uncertified")
    if not isinstance(causes, dict) or not causes or not all(
            isinstance(n, int) and not isinstance(n, bool) for n in causes.values()):
        return ""  # none, or a summary this version did not write
    words = {"coverage": "coverage only", "connectivity": "connectivity only",
             "connectivity+coverage": "connectivity and coverage only"}
    return " (not certified: " + ", ".join(
        f"{n} {words.get(c, c)}" for c, n in sorted(causes.items(), key=lambda x: -x[1])) + ")"


def _timing(s: dict) -> str:
    """The latency part of the summary line (runs with a latency allowance)."""
    lat = s.get("latency_s") or {}
    if not lat.get("allowance"):
        return ""
    late = sum((s.get("late_windows") or {}).values())
    med = lat.get("median")
    from sdpteam.world.record import timing_advice

    advice = timing_advice(s)
    return (f", command latency median {1e3 * med:.1f} ms (allowance {1e3 * lat['allowance']:.0f} ms)"
            if med is not None else "") + f", {late} late window(s) ({100 * (s.get('late_fraction') or 0):.2f}%)" \
        + (f" [{advice}]" if advice else "")


def run_team(scenario_path: str, out: str, epochs: int | None = None,
             agents_per_process: int | None = None, verbose: int = 0,
             secrets_dir: str | None = None, tls: bool = False, overwrite: bool = False,
             live: int | None = None) -> int:
    """Run the scenario as a distributed team on localhost; return the world's exit code.

    Every process gets fresh credentials of its role and the router the ACL
    (sdpteam.security), in a private temporary directory deleted at the end, or in
    ``secrets_dir`` (kept: e.g. its ``observer.json5`` lets a tool watch the run); with
    ``tls``, over mutual TLS as well. ``out`` must not hold a run already, unless
    ``overwrite`` (world.record.prepare_run_dir)."""
    from sdpteam.world.record import prepare_run_dir
    from sdpteam.coordinator import validate
    sc = load(scenario_path)
    report = validate(sc)
    if not report.ok:
        print(f"{sc.source}: refused:\n  " + "\n  ".join(map(str, report.violations)), file=sys.stderr)
        return 1
    path = str(Path(sc.source).resolve())
    out_dir = prepare_run_dir(out, overwrite)
    endpoint = f"{'tls' if tls else 'tcp'}/127.0.0.1:{free_port()}"
    per = agents_per_process or default_agents_per_process(len(sc.robots))
    # fresh credentials for this run only, readable by this user only, deleted at the end
    keep = secrets_dir is not None
    secret_dir = Path(secrets_dir) if keep else Path(tempfile.mkdtemp(prefix="sdpteam-secrets-"))
    secrets = write_secrets(secret_dir, agent_groups(sc.robot_ids, per), connect=[endpoint], listen=[endpoint],
                            tls=tls)
    cmds = team_commands(path, str(out_dir), endpoint, sc.robot_ids, epochs, per, secrets)
    if live is not None:
        live = live or free_port()
        cmds["world"] += ["--live", str(live)]
        print(f"sdpteam run: Foxglove live view on ws://127.0.0.1:{live} (Open connection, Foxglove "
              f"WebSocket; layout: {out_dir / 'foxglove_layout.json'}, written when the team is up)", file=sys.stderr)
    total = epochs or sc.epochs
    print(f"sdpteam run: {sc.name}: {len(sc.robots)} robots in {math.ceil(len(sc.robots) / per)} agent "
          f"process(es), router on {endpoint} (credentials and ACL for this run), {total} epochs -> {out_dir}", file=sys.stderr)
    logs = out_dir / "logs"
    logs.mkdir(exist_ok=True)
    procs: dict[str, subprocess.Popen] = {}
    stop = threading.Event()
    interrupted = False

    def on_signal(signum, _frame):
        nonlocal interrupted
        interrupted = True
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    progress = threading.Thread(target=_progress, args=(out_dir, total, stop), daemon=True)
    try:
        for name, argv in cmds.items():
            fh = (logs / f"{name}.log").open("w")
            procs[name] = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT,
                                           stdin=subprocess.DEVNULL, env=child_env())
        progress.start()
        world = procs["world"]
        lost_agents: set[str] = set()
        while not stop.is_set():
            if world.poll() is not None:
                break
            # others exit 0 when the world announces the end; anything else is a failure,
            # except an agent process: its robots are lost and the team goes on without them
            dead = [n for n, p in procs.items() if n != "world" and p.poll() not in (None, 0)]
            for name in sorted(n for n in dead if n.startswith("agent-") and n not in lost_agents):
                lost_agents.add(name)
                log.warning("run: %s exited (code %s); its robots are lost, the run goes on; see %s",
                            name, procs[name].returncode, logs)
                print(f"\nsdpteam run: {name} exited (code {procs[name].returncode}); its robots "
                      "are lost and the team goes on without them", file=sys.stderr)
            dead = [n for n in dead if not n.startswith("agent-")]
            if dead:
                log.error("run: %s exited early (code %s); see %s", ", ".join(dead),
                          procs[dead[0]].returncode, logs)
                print(f"\nsdpteam run: {', '.join(dead)} exited early; see {logs}", file=sys.stderr)
                break
            stop.wait(0.5)
    finally:
        stop.set()
        if progress.is_alive():
            progress.join()
        stop_processes(procs)
        if not keep:
            shutil.rmtree(secret_dir, ignore_errors=True)
        for s, h in old.items():
            signal.signal(s, h)
    code = procs["world"].returncode if "world" in procs else 1
    summary_file = out_dir / "summary.json"
    if summary_file.exists():
        s = json.loads(summary_file.read_text())
        print(f"sdpteam run: {summary_line(s)}", file=sys.stderr)
        if s.get("wrong_certificates"):
            print(f"sdpteam run: {s['wrong_certificates']} epoch(s) had a contact although executed "
                  "as certified: a certificate was wrong (see the world's log)", file=sys.stderr)
        print(f"sdpteam run: log, summary and figures in {out_dir}", file=sys.stderr)
    if interrupted:
        return 130
    return code if code is not None else 1
