"""Runs seeded instances of the dynamic-world classes (sdpteam.classes) with their robots
made differential-drive (unicycles), and the same instances with holonomic robots beside
them, closed loop without transport, and checks each from ground truth.

    python scenarios/sweep_unicycles.py                       # docs/robot-kinematics.md
    python scenarios/sweep_unicycles.py --offset 0.15 --turn 6 --classes gap --seeds 0-1

Each row: the epochs logged certified, the world's FCL contacts, the smallest margins of
axle centres over their tolerances (robot pairs, robots and obstacles) from the world's
poses, and the outcome.
"""

from __future__ import annotations

import argparse
import logging
import re
import sys
import time

import numpy as np

from sdpteam import classes, inprocess, scenario
from sdpteam.classes import seed_range
from sdpteam.coordinator import validate

CLASSES = ("chase", "cross", "irregular", "patrol", "lattice", "gap", "cup", "head_on")


def unicycles(text: str, offset: float, turn: float) -> str:
    """The scenario text with every robot a unicycle, ``offset`` m ahead of its axle and
    turning at up to ``turn`` rad/s."""
    return re.sub(r"\[robot_defaults\]\n", f'[robot_defaults]\nkinematics = "unicycle"\n'
                  f"axle_offset = {offset!r}\nmax_turn_rate = {turn!r}\n", text, count=1)


def margins(sc, records) -> tuple[float, float]:
    """The smallest distance between axle centres less their tolerance, and between an axle
    and an obstacle less theirs, over the epochs (m), in the team's dimension (also used by
    scenarios/sweep_3d.py)."""
    D = sc.dim
    p_r = np.array([r.proximity for r in sc.robots])
    p_o = np.array([o.proximity for o in sc.obstacles])
    iu = np.triu_indices(len(p_r), 1)
    rr = ro = np.inf
    for e in records:
        q = np.array(e["robots"])[:, :D]
        d = np.linalg.norm(q[:, None] - q[None], axis=2)
        rr = min(rr, float((d[iu] - np.maximum(p_r[:, None], p_r[None])[iu]).min(initial=np.inf)))
        if len(p_o):
            o = np.array(e["obstacles"]).reshape(-1, D)
            do = np.linalg.norm(q[:, None] - o[None], axis=2)
            ro = min(ro, float((do - np.maximum(p_r[:, None], p_o[None])).min()))
    return rr, ro


def simulate(text: str):
    """(scenario, team, epoch records, wall seconds) of the scenario run closed loop, or the
    line saying why validation refused it (also used by scenarios/sweep_3d.py)."""
    sc = scenario.loads(text)
    report = validate(sc)
    if not report.ok:
        return "refused: " + "; ".join(f"{v.kind} [{v.subject}]" for v in report.violations)
    team = inprocess.Team(sc)
    t0 = time.perf_counter()
    records = [team.epoch(k).record for k in range(sc.epochs)]
    return sc, team, records, time.perf_counter() - t0


def run(text: str) -> str:
    got = simulate(text)
    if isinstance(got, str):
        return got
    sc, team, records, _ = got
    rr, ro = margins(sc, records)
    return (f"certified {sum(r['certified'] for r in records)}/{len(records)}, "
            f"contacts {sum(r['contacts'] for r in records)}, margins {rr:.3f} / {ro:.3f} m, "
            f"{team.world.summary()['outcome']}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--offset", type=float, default=0.08, help="axle_offset (m), default 0.08")
    ap.add_argument("--turn", type=float, default=12.0, help="max_turn_rate (rad/s), default 12")
    ap.add_argument("--classes", default=",".join(CLASSES), help="comma-separated classes")
    ap.add_argument("--seeds", type=seed_range, default=[0, 1, 2], help="e.g. 0-2 (default)")
    ap.add_argument("--modes", default="lockstep,realtime")
    ap.add_argument("--no-holonomic", action="store_true", help="skip the holonomic comparison")
    args = ap.parse_args(argv)
    logging.disable(logging.WARNING)
    for mode in args.modes.split(","):
        for name in args.classes.split(","):
            for seed in args.seeds:
                text = classes.CLASSES[name](seed=seed, mode=mode)
                row = f"{mode:8s} {name}(seed={seed}): unicycles {run(unicycles(text, args.offset, args.turn))}"
                if not args.no_holonomic:
                    row += f" | holonomic {run(text)}"
                print(row, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
