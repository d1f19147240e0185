"""The sdpteam command: every process of the team, and the tools around them.

    sdpteam router --listen ENDPOINT
    sdpteam world SCENARIO --connect ENDPOINT --out DIR
    sdpteam agent SCENARIO --id ID [--id ID ...] --connect ENDPOINT
    sdpteam coordinator SCENARIO --connect ENDPOINT
    sdpteam run SCENARIO --out DIR [--overwrite]   # all of the above on localhost
    sdpteam secrets SCENARIO --out DIR --connect ENDPOINT   # credentials + ACL, by hand
    sdpteam alive ROLE NAME --connect ENDPOINT     # are they up? (a healthcheck)
    sdpteam check SCENARIO                    # validate a scenario and its initial state
    sdpteam check RUN_DIR                     # a run's outcome, as its exit code
    sdpteam bench --sizes 10x5,30x10          # epoch time per formulation, lattices and hard teams
    sdpteam plot DIR                          # redraw a run's figures
    sdpteam replay DIR                        # serve a recorded run to Foxglove
    sdpteam export DIR --mcap | --rosbag2     # its MCAP recording again, or a ROS 2 bag
    sdpteam animate DIR                       # a GIF of a run

SCENARIO is a path or the name of a bundled scenario (paper_formation, paper_tracking).
"""

from __future__ import annotations

import argparse
import logging
import sys

from .errors import SdpteamError

log = logging.getLogger("sdpteam")


def _count(least: int):
    """An argparse type: an integer >= ``least``, refused with the option's rule."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < least:
            raise argparse.ArgumentTypeError(f"must be >= {least}, got {v}")
        return v
    return parse


def _port(text: str) -> int:
    """An argparse type: a TCP port, 0 (a free one) to 65535."""
    v = _count(0)(text)
    if v > 65535:
        raise argparse.ArgumentTypeError(f"a port is at most 65535, got {v}")
    return v


def _seconds(text: str) -> float:
    """An argparse type: a finite number of seconds > 0."""
    import math
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds > 0, got {text}")
    return v


def _owner(text: str | None) -> tuple[int, int] | None:
    """--owner UID:GID as numbers, or None."""
    if text is None:
        return None
    try:
        uid, gid = (int(x) for x in text.split(":"))
    except ValueError:
        raise SdpteamError(f"--owner: expected UID:GID (two integers), got {text!r}") from None
    if uid < 0 or gid < 0:
        raise SdpteamError(f"--owner: ids must be >= 0, got {text!r}")
    return uid, gid


def _setup_logging(verbose: int, role: str) -> None:
    level = logging.WARNING - 10 * min(verbose + 1, 2)  # default INFO; -v DEBUG
    logging.basicConfig(level=level, format=f"%(asctime)s {role:>11} %(levelname)s %(message)s",
                        datefmt="%H:%M:%S", stream=sys.stderr)
    # cvxpy's "solution may be inaccurate" is reported through the epoch record instead
    import warnings
    warnings.filterwarnings("ignore", message="Solution may be inaccurate")


def _scenario(path: str):
    from .scenario import load
    return load(path)


def cmd_router(args) -> int:
    from .zsession import config_from_args, run_router
    from .zsession import load_config
    watch = None if args.exit_with_world in (None, "") else load_config(args.exit_with_world)
    run_router(config=config_from_args(args, "router"),
               exit_with_world=args.prefix if args.exit_with_world is not None else None, watch=watch)
    return 0


def cmd_world(args) -> int:
    from sdpteam.world.node import main
    from .zsession import config_from_args
    return main(config_from_args(args, "client"), _scenario(args.scenario), args.out, args.prefix,
                epochs=args.epochs, wait_timeout=args.wait_timeout, stall_timeout=args.stall_timeout,
                figures=not args.no_figures, overwrite=args.overwrite, live=args.live,
                owner=_owner(args.owner))


def cmd_agent(args) -> int:
    from sdpteam.agents.node import main
    from .zsession import config_from_args
    return main(config_from_args(args, "client"), _scenario(args.scenario), args.id, args.prefix)


def cmd_coordinator(args) -> int:
    from sdpteam.coordinator.node import main
    from .zsession import config_from_args
    return main(config_from_args(args, "client"), _scenario(args.scenario), args.prefix, standby=args.standby)


def cmd_alive(args) -> int:
    """Exit 0 when every named member of the role holds its liveliness token, else 1 (a
    container healthcheck)."""
    import zenoh

    from .node import Liveliness
    from .zsession import config_from_args
    with zenoh.open(config_from_args(args, "client")) as session:
        watch = Liveliness(session, args.role, args.prefix)
        try:
            ok = watch.wait_for(args.name, args.timeout)
            missing = sorted(set(args.name) - watch.snapshot())
        finally:
            watch.undeclare()
    if not ok:
        print(f"sdpteam alive: not alive: {args.role} {', '.join(missing)}", file=sys.stderr)
        return 1
    return 0


def cmd_run(args) -> int:
    from .launch import run_team
    return run_team(args.scenario, args.out, epochs=args.epochs, agents_per_process=args.agents_per_process,
                    verbose=args.verbose, secrets_dir=args.secrets, tls=args.tls,
                    overwrite=args.overwrite, live=args.live)


def cmd_secrets(args) -> int:
    from .launch import agent_groups
    from .security import write_secrets
    sc = _scenario(args.scenario)
    per = args.agents_per_process or 1
    if per < 1:
        raise SdpteamError(f"--agents-per-process must be >= 1, got {per}")
    groups = agent_groups(sc.robot_ids, per)
    files = write_secrets(args.out, groups, connect=args.connect, listen=args.listen or args.connect,
                          prefix=args.prefix, passwords_path=args.passwords_path, replace=args.replace,
                          tls=args.tls)
    scen = args.scenario
    print(f"{files.directory}: credentials and ACL for {sc.name} ({len(sc.robot_ids)} robots, "
          f"{len(groups)} agent process(es)); keep it private, never commit it. Start:")
    print(f"  sdpteam router --config {files.router}")
    print(f"  sdpteam coordinator {scen} --config {files.clients['coordinator']}")
    print(f"  sdpteam coordinator {scen} --standby --config {files.clients['standby']}   # optional")
    for name, group in groups.items():
        ids = " ".join(f"--id {r}" for r in group)
        print(f"  sdpteam agent {scen} {ids} --config {files.agent(name)}")
    print(f"  sdpteam world {scen} --out DIR --config {files.clients['world']}")
    print(f"  (read-only tools: --config {files.clients['observer']})")
    return 0


def _check_run(path) -> int:
    """A run directory's outcome (summary.json), printed and returned as its exit code
    (sdpteam.protocol.OUTCOMES)."""
    import json
    from pathlib import Path
    from .protocol import OUTCOMES
    f = Path(path) / "summary.json"
    if not f.is_file():
        raise SdpteamError(f"{path}: a directory but no run summary in it (summary.json)")
    try:
        s = json.loads(f.read_text())
        outcome = s["outcome"]
        code = OUTCOMES[outcome]
    except (ValueError, KeyError, TypeError) as exc:
        raise SdpteamError(f"{f}: not a run summary with a known outcome ({exc!r})") from None
    detail = ""
    if outcome == "stalled":
        from sdpteam.world.record import stall_detail
        detail = f" ({stall_detail(s)})"
    elif outcome == "unsafe":
        detail = f": {s.get('collisions')} FCL contact(s), {s.get('wrong_certificates')} wrong certificate(s)"
    from .launch import uncertified_detail
    print(f"{path}: {outcome}{detail} (goal error {s.get('goal_error')}, shape error "
          f"{s.get('shape_error')}, coverage {s.get('coverage_fraction')}, certified "
          f"{s.get('certified_fraction')}{uncertified_detail(s)})")
    return code


def cmd_check(args) -> int:
    from pathlib import Path

    from sdpteam.coordinator import validate

    if Path(args.scenario).is_dir():
        return _check_run(args.scenario)
    sc = _scenario(args.scenario)
    report = validate(sc)
    if report.ok:
        print(f"{sc.source}: ok: {len(sc.robots)} robots, {len(sc.obstacles)} obstacles, "
              f"{len(sc.targets)} targets; {report}")
        note = sc.pincer_note()
        if note:
            print(f"{sc.source}: {note}")
        return 0
    print(f"{sc.source}: refused:", file=sys.stderr)
    for v in report.violations:
        print(f"  {v}", file=sys.stderr)
    return 1


def cmd_bench(args) -> int:
    from .bench import main as bench_main
    return bench_main(args)


def cmd_plot(args) -> int:
    from sdpteam.world.figures import plot_run
    for p in plot_run(_run_dir(args.dir)):
        print(p)
    return 0


SCENARIO_HELP = "a scenario file, or the name of a bundled one (paper_formation, paper_tracking)"


def _run_dir(path: str):
    from pathlib import Path
    d = Path(path)
    if not d.is_dir():
        raise SdpteamError(f"{d}: {'not a directory' if d.exists() else 'no such directory'}; "
                           "give a run directory (the --out of sdpteam run or sdpteam world)")
    if not (d / "epochs.jsonl").is_file():
        raise SdpteamError(f"{d}: not a run directory (no epochs.jsonl in it)")
    return d


def cmd_export(args) -> int:
    d = _run_dir(args.dir)
    if not (args.mcap or args.rosbag2):
        raise SdpteamError("export: name a format (--mcap, --rosbag2)")
    if args.mcap:
        from sdpteam.world.recording import write_mcap
        print(write_mcap(d))
    if args.rosbag2:
        from sdpteam.world.rosbag import export_rosbag2
        print(export_rosbag2(d))
    return 0


def cmd_animate(args) -> int:
    d = _run_dir(args.dir)
    if not args.speed > 0:
        raise SdpteamError(f"--speed must be > 0, got {args.speed}")
    from sdpteam.world.animate import animate_run
    print(animate_run(d, args.output, max_frames=args.max_frames, speed=args.speed))
    return 0


def cmd_replay(args) -> int:
    d = _run_dir(args.dir)
    if not args.speed >= 0:
        raise SdpteamError(f"--speed must be >= 0 (0: as fast as possible), got {args.speed}")
    from sdpteam.world.recording import serve
    sent = serve(d, port=args.port, host=args.host, speed=args.speed, loop=args.loop,
                 ready=lambda port: print(f"sdpteam replay: {d} on ws://{args.host}:{port} "
                                          "(Foxglove: Open connection, Foxglove WebSocket)",
                                          file=sys.stderr, flush=True))
    print(f"sdpteam replay: {sent} epochs sent", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__
    from .zsession import add_common_args

    doc = __doc__.split("\n\n")
    p = argparse.ArgumentParser(prog="sdpteam", description=doc[0],
                                epilog="commands:\n" + doc[1] + "\n\n" + doc[2]
                                + "\n\nsdpteam COMMAND --help describes each command and its options.",
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"sdpteam {__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0,
                   help="more log output (the team's processes log at INFO; -v for DEBUG)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, help: str, description: str | None = None):
        return sub.add_parser(name, help=help, description=description or help[0].upper() + help[1:] + ".")

    def run_dir_args(cmd) -> None:  # run and world: where the run goes, and for how long
        cmd.add_argument("scenario", help=SCENARIO_HELP)
        cmd.add_argument("--out", required=True, help="run directory to write")
        cmd.add_argument("--overwrite", action="store_true",
                         help="replace the run already in --out (its log, summary, figures and logs/)")
        cmd.add_argument("--epochs", type=_count(1), default=None,
                         help="override the scenario's epoch count (>= 1)")
        cmd.add_argument("--live", metavar="PORT", type=_port, nargs="?", const=8765, default=None,
                         help="serve the run to Foxglove as it goes, over its WebSocket protocol on "
                              "127.0.0.1:PORT (default 8765; 0 picks a free port)")

    r = command("router", "a zenoh router hosted by eclipse-zenoh (no zenohd needed)")
    r.add_argument("--exit-with-world", metavar="OBSERVER_CONFIG", nargs="?", const="", default=None,
                   help="end once the team's world has come and gone (the run ended) and the "
                        "rest of the team has left, or 10 s after (docker-compose.yml); with "
                        "access control on, name the observer's configuration to watch the team with "
                        "(e.g. /secrets/team/observer.json5 of sdpteam secrets)")
    add_common_args(r)
    r.set_defaults(func=cmd_router)

    w = command("world", "the world simulator: ground truth, sensing, FCL audit, run log",
                "The world simulator: integrates the robots' motion from the commands their "
                "agents apply, senses for them, audits every tick with FCL and writes the run "
                "directory (epochs.jsonl, summary.json, figures). Exits with the run's outcome "
                "code (0 reached, 4 unfinished, 5 stalled, 6 unsafe; 1 stopped early, 2 refused, "
                "3 the team never came up).")
    run_dir_args(w)
    w.add_argument("--wait-timeout", type=_seconds, default=120.0,
                   help="seconds to wait for the team to come up (default 120)")
    w.add_argument("--stall-timeout", type=_seconds, default=30.0,
                   help="lockstep: seconds an epoch may wait for its commands before the run is "
                        "ended (default 30)")
    w.add_argument("--no-figures", action="store_true", help="do not draw the run's figures at the end")
    w.add_argument("--owner", metavar="UID:GID", default=None,
                   help="hand the run directory and what the run wrote to this user and group at the "
                        "end (a world in a container writes as root; docker-compose.yml passes the "
                        "invoking user's)")
    add_common_args(w)
    w.set_defaults(func=cmd_world)

    a = command("agent", "one robot's agent (or several, each its own agent)",
                "Robot agents: each reports its robot's pose, applies the coordinator's commands "
                "within their windows, clamps them to its limits and holds on its watchdog.")
    a.add_argument("scenario", help=SCENARIO_HELP)
    a.add_argument("--id", action="append", required=True, help="robot id (repeatable)")
    add_common_args(a)
    a.set_defaults(func=cmd_agent)

    c = command("coordinator", "collects reports and solves the certified SDP each epoch")
    c.add_argument("scenario", help=SCENARIO_HELP)
    c.add_argument("--standby", action="store_true",
                   help="wait for the primary coordinator's liveliness to go, then take over with a newer term")
    add_common_args(c)
    c.set_defaults(func=cmd_coordinator)

    al = command("alive", "exit 0 if the named processes of a role are up (a healthcheck)",
                 "Exit 0 when every NAME of ROLE holds its liveliness token on the team's router "
                 "(e.g. 'alive world main', 'alive agent r0'), else 1 after --timeout. With "
                 "access control on, give an observer's --config.")
    al.add_argument("role", choices=("world", "coordinator", "agent"), help="the role")
    al.add_argument("name", nargs="+", help="process names (the world and coordinator: main; "
                                            "an agent: its robot id)")
    al.add_argument("--timeout", type=_seconds, default=5.0, help="seconds to wait (default 5)")
    add_common_args(al)
    al.set_defaults(func=cmd_alive)

    run = command("run", "the whole team as separate processes on localhost",
                  "Run the whole team on localhost: a router on a free port, the coordinator, the "
                  "agents and the world, each its own process with fresh credentials of its role. "
                  "Shows progress, prints a summary line with the outcome and exits with the "
                  "world's code (0 reached, 4 unfinished, 5 stalled, 6 unsafe).")
    run_dir_args(run)
    run.add_argument("--agents-per-process", type=_count(1), default=None,
                     help="robots hosted per agent process (default: 1, or more for large teams)")
    run.add_argument("--secrets", metavar="DIR", default=None,
                     help="keep the run's credentials in DIR (new; e.g. DIR/observer.json5 lets a tool "
                          "watch the run); default: a private temporary directory, deleted at the end")
    run.add_argument("--tls", action="store_true",
                     help="run the team over mutual TLS too (a CA and certificates for the run; needs openssl)")
    run.set_defaults(func=cmd_run)

    se = command("secrets", "credentials and an access-control list for a team started by hand",
                 "Write fresh per-process credentials (zenoh user/password) and the "
                 "router's access-control list for SCENARIO's team into --out: "
                 "only the coordinator may command, only the world may observe "
                 "and announce, each agent only for its own robots.")
    se.add_argument("scenario", help=SCENARIO_HELP)
    se.add_argument("--out", required=True, help="directory to create (mode 0700; never commit it)")
    se.add_argument("--connect", metavar="ENDPOINT", action="append", required=True,
                    help="the router endpoint the clients connect to, e.g. tcp/10.0.0.1:7447")
    se.add_argument("--listen", metavar="ENDPOINT", action="append", default=None,
                    help="the endpoint the router listens on, e.g. tcp/0.0.0.0:7447 (default: --connect)")
    se.add_argument("--agents-per-process", type=_count(1), default=None,
                    help="robots hosted per agent process (default 1)")
    se.add_argument("--passwords-path", default=None,
                    help="the password file's path as the router sees it (e.g. in a container)")
    se.add_argument("--tls", action="store_true",
                    help="also mutual TLS: a private CA and certificates for the router and every process "
                         "(endpoints must be tls/HOST:PORT; needs openssl)")
    se.add_argument("--replace", action="store_true",
                    help="overwrite secrets already in --out with fresh ones")
    se.add_argument("--prefix", default="sdpteam", help="key expression prefix of this team")
    se.set_defaults(func=cmd_secrets)

    ch = command("check", "validate a scenario and its initial state, or report a run directory's outcome",
                 "Validate a scenario and its initial state (exit code 0 accepted, 1 refused, 2 "
                 "unreadable), or report a run directory's outcome as its exit code (0 reached, "
                 "4 unfinished, 5 stalled, 6 unsafe).")
    ch.add_argument("scenario", help="a scenario (path or bundled name) or a run directory")
    ch.set_defaults(func=cmd_check)

    b = command("bench", "epoch time of each formulation on lattices and hard teams")
    b.add_argument("--sizes", default="10x5,30x10",
                   help="lattice teams: robots x obstacles, comma separated ('' for none)")
    b.add_argument("--epochs", type=int, default=30,
                   help="epochs timed per size and formulation (default 30)")
    b.add_argument("--seed", type=int, default=0, help="seed of the lattices' jitter and obstacles (default 0)")
    b.add_argument("--formulations", default=None, help="comma separated (default: all)")
    b.add_argument("--budget", type=float, default=60.0,
                   help="seconds one formulation may spend at one size; larger ones are skipped")
    b.add_argument("--hard", default="all",
                   help="hard instances, comma separated: star, random, rows, chase, coverage, "
                        "stretch (default all; 'none' for none)")
    b.add_argument("--hard-epochs", type=int, default=None,
                   help="epochs of each hard instance (default: its own, 130-250)")
    b.add_argument("--json", action="store_true", help="print the rows as JSON")
    b.add_argument("--figure", default=None, help="write the scaling figure (PNG) here")
    b.set_defaults(func=cmd_bench)

    ex = command("export", "write a run directory's recording (MCAP for Foxglove, or a ROS 2 bag)",
                 "From DIR's log: --mcap writes DIR/run.mcap and DIR/foxglove_layout.json (every "
                 "run writes them at its end; this writes them again, e.g. after a crash); "
                 "--rosbag2 writes DIR/rosbag2/, a ROS 2 bag of standard message types.")
    ex.add_argument("dir", help="a run directory (the --out of sdpteam run or sdpteam world)")
    ex.add_argument("--mcap", action="store_true", help="MCAP with Foxglove schemas, and its layout")
    ex.add_argument("--rosbag2", action="store_true",
                    help="a ROS 2 bag (DIR/rosbag2/, sqlite3) of standard message types")
    ex.set_defaults(func=cmd_export)

    an = command("animate", "write an animation (GIF) of a recorded run")
    an.add_argument("dir", help="a run directory (the --out of sdpteam run or sdpteam world)")
    an.add_argument("--output", default=None, help="the GIF to write (default DIR/run.gif)")
    an.add_argument("--max-frames", type=_count(1), default=200,
                    help="at most this many frames; a longer run is subsampled (default 200)")
    an.add_argument("--speed", type=float, default=1.0, help="times the simulated pace (default 1)")
    an.set_defaults(func=cmd_animate)

    rp = command("replay", "serve a recorded run to Foxglove over its WebSocket protocol",
                 "Serve a run directory's log to Foxglove (Open connection, Foxglove WebSocket, "
                 "ws://HOST:PORT) at its simulated pace; open foxglove_layout.json for its panels.")
    rp.add_argument("dir", help="a run directory (the --out of sdpteam run or sdpteam world)")
    rp.add_argument("--port", type=_port, default=8765, help="port to listen on (default 8765; 0: a free one)")
    rp.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    rp.add_argument("--speed", type=float, default=1.0,
                    help="times the simulated pace (default 1; 0: as fast as possible)")
    rp.add_argument("--loop", action="store_true", help="start again at the end, until interrupted")
    rp.set_defaults(func=cmd_replay)

    pl = command("plot", "(re)draw the figures of a run directory")
    pl.add_argument("dir", help="a run directory (the --out of sdpteam run or sdpteam world)")
    pl.set_defaults(func=cmd_plot)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _setup_logging(args.verbose, args.command)
    try:
        return args.func(args)
    except SdpteamError as exc:
        print(f"sdpteam {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
