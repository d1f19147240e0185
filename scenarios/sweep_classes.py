"""Runs seeded instances of the dynamic-world classes (sdpteam.classes) closed loop, without
transport, in lockstep and with a 50 ms latency allowance, and checks each from ground truth.

    python scenarios/sweep_classes.py            # the sweep of docs/safety.md; --json for the rows
    python scenarios/sweep_classes.py --quick    # a few instances of each class
    python scenarios/sweep_classes.py --chase 200  # only chases: seeds 0-199, 5-9 robots, 1-4 chasers
    python scenarios/sweep_classes.py --liveness 10  # gaps, cups, head-on rows, fast targets,
                                                     # enclosed goals: 10 seeds of each
    python scenarios/sweep_classes.py --zenoh 3  # the first 3 of each liveness class, each
        # run by `sdpteam run` over zenoh in real time (one after another; --dt 0.2 s)
    python scenarios/sweep_classes.py --chase 40 --late 0.1  # and, with the latency, every
        # robot's command late with probability 0.1 each epoch (never twice in a row; the
        # contingency of one late window covered: [world] late_windows = 1; --late-windows 0
        # for the control: a late command is a plain hold; --late-run 2: two in a row;
        # --late-team: the whole team's commands late in the same epochs)

Every row is recomputed from the world's ground truth at every integration substep (pairs
inside their tolerance; over zenoh, at every epoch, next to the world's FCL audit of every
substep), with the world's FCL count and the epochs logged certified. The
instances are drawn from a fixed seed, so the sweep is reproducible; none of them is in the
test suite.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from multiprocessing import Pool
from pathlib import Path

import numpy as np

from sdpteam import classes, inprocess, scenario
from sdpteam.coordinator import validate


def instances(quick: bool) -> list[tuple[str, dict, float | None]]:
    rng = random.Random(2026)
    k = 2 if quick else 1
    out = []
    for s in range(100, 100 + 16 // k):
        out.append(("chase", {"seed": s, "n": rng.choice([5, 6, 7, 8, 9]), "chasers": rng.choice([1, 2, 3, 4]),
                              "ratio": 0.8}, None))
    for s in range(200, 200 + 8 // k):
        out.append(("cross", {"seed": s, "speed": rng.choice([1.2, 1.5, 2.0]), "crossers": rng.choice([4, 6])}, None))
    for s in range(300, 300 + 4 // k):
        out.append(("head_on", {"seed": s, "per_row": rng.choice([3, 4, 5])}, None))
    for s in range(400, 400 + 6 // k):
        out.append(("patrol", {"seed": s, "speed": rng.choice([0.7, 0.9, 1.2]),
                               "max_accel": rng.choice([1.0, 3.0, math.inf])}, None))
    for s in range(500, 500 + 4 // k):
        out.append(("irregular", {"seed": s, "n": 24, "shape": rng.choice(["star", "random"]), "epochs": 250}, None))
    return [(c, kw, lat) for c, kw, _ in out for lat in (None, 0.05)]


def chase_instances(count: int) -> list[tuple[str, dict, float | None]]:
    """``count`` chases, seed s with 5 + s % 5 robots and 1 + s % 4 chasers at 0.8 x the
    robots' speed, 200 epochs, in lockstep and with the latency allowance."""
    out = [("chase", {"seed": s, "n": 5 + s % 5, "chasers": 1 + s % 4, "ratio": 0.8, "epochs": 200}, None)
           for s in range(count)]
    return [(c, kw, lat) for c, kw, _ in out for lat in (None, 0.05)]


def liveness_instances(count: int) -> list[tuple[str, dict, float | None]]:
    """``count`` instances of each liveness class (issue 10), parameters drawn from a fixed
    seed, in lockstep and with the latency allowance."""
    rng = random.Random(2027)
    out = []
    for s in range(600, 600 + count):
        rows, cols = rng.choice([(2, 3), (3, 2), (2, 2), (3, 3)])
        out.append(("gap", {"seed": s, "rows": rows, "cols": cols, "width": rng.choice([0.1, 0.2, 0.4, 0.8])}, None))
        out.append(("cup", {"seed": s, "n": rng.choice([4, 5, 6, 8]), "depth": rng.choice([2.0, 3.0, 4.0]),
                            "opening": rng.choice([4.0, 5.0, 6.0])}, None))
        out.append(("head_on", {"seed": s, "per_row": rng.choice([2, 3, 4, 5]), "gap": rng.choice([2.0, 2.6])}, None))
        out.append(("track", {"seed": s, "speed": rng.choice([1.1, 1.3, 1.45, 1.6]), "legs": rng.choice([2, 3, 4])}, None))
        out.append(("enclosed", {"seed": s, "n": rng.choice([3, 4, 6])}, None))
    return [(c, kw, lat) for c, kw, _ in out for lat in (None, 0.05)]


def _summary(sc, logs) -> dict:
    """The world's summary of an in-process run."""
    from sdpteam.world.core import WorldCore
    core = WorldCore(sc)
    core.epochs = [e.record for e in logs]
    core.contacts = sum(e.record["contacts"] for e in logs)
    return core.summary()


def run_one(job) -> dict:
    cls, kw, latency = job[:3]
    late_p = job[3] if len(job) > 3 else 0.0
    late_windows = job[4] if len(job) > 4 else 1
    late_run = job[5] if len(job) > 5 else 1
    late_team = job[6] if len(job) > 6 else False
    sc = scenario.loads(classes.CLASSES[cls](**kw), f"{cls}{kw}")
    row = {"class": cls, "args": kw, "latency": latency or 0.0, "late_p": late_p}
    if not validate(sc).ok:
        return {**row, "invalid": str(validate(sc))}
    if latency is not None:
        sc = dataclasses.replace(sc, world=dataclasses.replace(
            sc.world, latency=latency, late_windows=late_windows if late_p else sc.world.late_windows))
    late = inprocess.late_commands(sc, late_p, kw.get("seed", 0), run=late_run, team=late_team) if late_p else set()
    t0 = time.time()
    logs = inprocess.run(sc, keep_substeps=True, late=late)
    p_r = np.array([r.proximity for r in sc.robots])
    p_o = np.array([o.proximity for o in sc.obstacles])
    iu = np.triu_indices(len(p_r), 1)
    need_rr = np.maximum(p_r[:, None], p_r[None])[iu]
    inside = 0
    worst = np.inf
    for e in logs:
        bad = False
        for robots, obstacles, _ in e.substep_truth:
            q = robots[:, :2]
            m = (np.linalg.norm(q[:, None] - q[None], axis=2)[iu] - need_rr).min(initial=np.inf)
            if len(p_o):
                m = min(m, (np.linalg.norm(q[:, None] - obstacles[None], axis=2)
                            - np.maximum(p_r[:, None], p_o[None])).min())
            worst = min(worst, m)
            bad |= m < -1e-9
        inside += bad
    statuses = Counter(e.record["status"] for e in logs)
    summary = _summary(sc, logs)
    return {**row, "epochs": len(logs), "outcome": summary["outcome"], "coverage": summary["coverage_fraction"],
            "uncertified": summary["uncertified"], "seconds": round(time.time() - t0, 1),
            "fcl_contacts": int(sum(e.record["contacts"] for e in logs)),
            "epochs_inside": int(inside), "min_margin": float(worst),
            "certified": float(np.mean([e.record["certified"] for e in logs])),
            "contact_logged_certified": sum(1 for e in logs if e.record["contacts"] and e.record["certified"]),
            "statuses": dict(statuses), "late_commands": len(late),
            "uncovered": sum(len(e.record.get("uncovered") or ()) for e in logs),
            "epoch_ms_median": float(np.median([e.result.epoch_ms for e in logs if e.result]))}


def run_zenoh(cls: str, kw: dict, dt: float, workdir: Path) -> dict:
    """One instance as a distributed team (`sdpteam run`) in real time at epochs of ``dt``
    (the simulated time of the class kept; the allowance the default 0.8 dt), checked from
    the recorded ground truth at every epoch."""
    from sdpteam.world.record import read_run
    text = classes.CLASSES[cls](**kw, mode="realtime")
    sc = scenario.loads(text, f"{cls}{kw}")
    epochs = max(1, round(sc.epochs * sc.dt / dt))
    text = re.sub(r"^dt = .*$", f"dt = {dt}", text, count=1, flags=re.M)
    text = re.sub(r"^epochs = .*$", f"epochs = {epochs}", text, count=1, flags=re.M)
    name = f"{cls}_{kw['seed']}"
    path, out = workdir / f"{name}.toml", workdir / name
    path.write_text(text)
    t0 = time.time()
    # its own session: on a timeout the whole team (router, world, agents) is ended
    proc = subprocess.Popen([sys.executable, "-m", "sdpteam", "run", str(path), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        _, err = proc.communicate(timeout=60 + 4 * epochs * dt)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            _, err = proc.communicate()
        err = f"timed out after {time.time() - t0:.0f} s; " + (err or "")
    row = {"class": cls, "args": kw, "latency": "realtime", "exit": proc.returncode,
           "seconds": round(time.time() - t0, 1)}
    if not (out / "summary.json").is_file():
        return {**row, "invalid": f"no summary (exit {proc.returncode}): {err[-500:]}"}
    s = json.loads((out / "summary.json").read_text())
    header, recs = read_run(out)
    p_r = np.array([x["proximity"] for x in header["robots"]])
    p_o = np.array([o["proximity"] for o in header["obstacles"]])
    iu = np.triu_indices(len(p_r), 1)
    need_rr = np.maximum(p_r[:, None], p_r[None])[iu]
    inside, worst = 0, np.inf
    for e in recs:
        q, o = np.array(e["robots"])[:, :2], np.array(e["obstacles"]).reshape(-1, 2)
        m = (np.linalg.norm(q[:, None] - q[None], axis=2)[iu] - need_rr).min(initial=np.inf)
        if len(o):
            m = min(m, (np.linalg.norm(q[:, None] - o[None], axis=2) - np.maximum(p_r[:, None], p_o[None])).min())
        worst = min(worst, m)
        inside += bool(m < -1e-9)
    return {**row, "epochs": len(recs), "outcome": s["outcome"], "coverage": s["coverage_fraction"],
            "uncertified": s.get("uncertified") or {}, "fcl_contacts": s["collisions"],
            "epochs_inside": inside, "min_margin": float(worst), "certified": s["certified_fraction"] or 0.0,
            "contact_logged_certified": sum(1 for e in recs if e["contacts"] and e["certified"]),
            "late_fraction": s.get("late_fraction"), "unplanned": s.get("unplanned_epochs"),
            "statuses": s["statuses"]}


def _causes(rs) -> str:
    """The uncertified epochs of some rows, by cause."""
    total = Counter()
    for r in rs:
        total.update(r.get("uncertified") or {})
    return " ".join(f"{c}:{n}" for c, n in sorted(total.items())) or "-"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a few instances of each class")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    ap.add_argument("--chase", type=int, metavar="N", help="only N chase instances (seeds 0 to N-1)")
    ap.add_argument("--liveness", type=int, metavar="N", help="only N instances of each liveness class")
    ap.add_argument("--late", type=float, default=0.0, metavar="P",
                    help="with the latency allowance, each robot's command late with probability P "
                         "each epoch (never twice in a row), [world] late_windows = 1")
    ap.add_argument("--late-windows", type=int, default=1, metavar="K",
                    help="with --late: the contingency windows covered ([world] late_windows; 0: a "
                         "late command is a plain hold, nothing grown, the control)")
    ap.add_argument("--late-run", type=int, default=1, metavar="R",
                    help="with --late: each late run is R late commands in a row (default 1)")
    ap.add_argument("--late-team", action="store_true",
                    help="with --late: the runs are the whole team's (every robot late in the same "
                         "epochs, as on a loaded machine), not each robot's own")
    ap.add_argument("--zenoh", type=int, metavar="N",
                    help="the first N instances of each liveness class over zenoh in real time")
    ap.add_argument("--dt", type=float, default=0.2, help="with --zenoh: the epoch (s)")
    ap.add_argument("--processes", type=int, default=2)
    args = ap.parse_args(argv)
    if not 0 <= args.late < 1:
        ap.error(f"--late must be in [0, 1), got {args.late}")
    if args.late_run < 1:
        ap.error(f"--late-run must be at least 1, got {args.late_run}")
    if not 0 <= args.late_windows <= 20:
        ap.error(f"--late-windows must be in [0, 20], got {args.late_windows}")
    for name in ("chase", "liveness", "zenoh"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            ap.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    jobs = (chase_instances(args.chase) if args.chase else
            liveness_instances(args.liveness) if args.liveness else instances(args.quick))
    if args.late:  # the late commands are injected where there is a latency allowance
        jobs = [(c, kw, lat, args.late if lat else 0.0, args.late_windows, args.late_run, args.late_team)
                for c, kw, lat in jobs]
    if args.zenoh:
        if args.chase or args.liveness or args.late or args.quick:
            ap.error("--zenoh runs the liveness classes on its own: drop --chase, --liveness, --late and --quick")
        if not 0.02 <= args.dt <= 1.0:
            ap.error(f"--dt must be in [0.02, 1] s, got {args.dt}")
        jobs = [(c, kw, "realtime") for c, kw, lat in liveness_instances(args.zenoh) if lat is None]
    rows = []

    def show(k, row):
        rows.append(row)
        print(f"  {k}/{len(jobs)} {row['class']} {row['args']} latency {row['latency']}: "
              + (row.get("invalid") or f"{row['fcl_contacts']} contacts, certified {row['certified']:.3f} "
                 f"(uncertified {_causes([row])}), {row['outcome']}"), file=sys.stderr, flush=True)

    if args.zenoh:  # one team at a time: two on two cores would make each other late
        with tempfile.TemporaryDirectory(prefix="sweep-zenoh-") as tmp:
            for k, (c, kw, _) in enumerate(jobs, 1):
                show(k, run_zenoh(c, kw, args.dt, Path(tmp)))
    else:
        with Pool(args.processes) as pool:
            for k, row in enumerate(pool.imap_unordered(run_one, jobs), 1):
                show(k, row)
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"{'class':10} {'mode':9} {'runs':>4} {'epochs':>6} {'FCL contacts':>12} {'runs w/ contact':>15} "
          f"{'epochs inside':>13} {'certified':>9} {'contact+certified':>17}  uncertified; outcomes")
    for cls in dict.fromkeys(r["class"] for r in rows):
        for lat in (0.0, 0.05, "realtime"):
            rs = [r for r in rows if r["class"] == cls and r["latency"] == lat and "invalid" not in r]
            if not rs:
                continue
            mode = ("lockstep" if lat == 0 else "realtime" if lat == "realtime" else f"L=50ms, {args.late:g} late x{args.late_run}"
                    f"{' (team)' if args.late_team else ''}, K={args.late_windows}"
                    if args.late else "L=50ms")
            print(f"{cls:10} {mode:9} {len(rs):4d} {sum(r['epochs'] for r in rs):6d} "
                  f"{sum(r['fcl_contacts'] for r in rs):12d} {sum(1 for r in rs if r['fcl_contacts']):15d} "
                  f"{sum(r['epochs_inside'] for r in rs):13d} "
                  f"{np.mean([r['certified'] for r in rs]):9.3f} {sum(r['contact_logged_certified'] for r in rs):17d}  "
                  + f"{_causes(rs)}; "
                  + (f"{sum(r['late_commands'] for r in rs)} late commands, {sum(r['uncovered'] for r in rs)} "
                     "uncovered; " if args.late and lat and lat != "realtime" else "")
                  + ", ".join(f"{o} {c}" for o, c in sorted(Counter(r["outcome"] for r in rs).items())))
    invalid = [r for r in rows if "invalid" in r]
    if invalid:
        print(f"{len(invalid)} instance(s) refused by validation", file=sys.stderr)
    for r in sorted((r for r in rows if r.get("fcl_contacts")), key=lambda r: (r["class"], r["latency"])):
        print(f"  contacts: {r['class']} {r['args']} latency {r['latency']}: {r['fcl_contacts']}, "
              f"certified {r['certified']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
