"""Runs seeded 3-D flights (sdpteam.classes.flight) closed loop without transport, in both
modes, and checks each from the world's ground truth in 3-D.

    python scenarios/sweep_3d.py                        # docs/three-d.md
    python scenarios/sweep_3d.py --seeds 0-29 --n 12 --speed 1.2 --modes realtime

Each row: the epochs logged certified, the world's FCL contacts (robot pairs, obstacles and
the floor), the smallest margins over their tolerances from the world's positions (robot
pairs, robots and obstacles, robots and the floor), whether the radio range graph was
connected in every epoch, and the outcome.
"""

from __future__ import annotations

import argparse
import logging
import sys

import numpy as np

from sweep_unicycles import margins as pair_margins, simulate  # (beside this script)

from sdpteam import classes
from sdpteam.classes import seed_range


def margins(sc, records) -> tuple[float, float, float, bool]:
    """From the recorded positions (m): the smallest robot-pair and robot-obstacle distance
    less their tolerance, the lowest height above floor + p / 2, and whether the range graph
    was connected in every epoch."""
    rr, ro = pair_margins(sc, records)
    p_r = np.array([r.proximity for r in sc.robots])
    comm = np.array([r.comm_range for r in sc.robots])
    fl = np.inf
    connected = True
    for e in records:
        q = np.array(e["robots"])[:, :3]
        d = np.linalg.norm(q[:, None] - q[None], axis=2)
        if sc.world.floor is not None:
            fl = min(fl, float((q[:, 2] - sc.world.floor - p_r / 2).min()))
        adj = (d <= np.minimum(comm[:, None], comm[None])).astype(int)
        reach = np.linalg.matrix_power(adj + np.eye(len(adj), dtype=int), len(adj))
        connected &= bool((reach[0] > 0).all())
    return rr, ro, fl, connected


def run(text: str) -> str:
    got = simulate(text)
    if isinstance(got, str):
        return got
    sc, team, records, wall = got
    rr, ro, fl, conn = margins(sc, records)
    s = team.world.summary()
    return (f"certified {sum(r['certified'] for r in records)}/{len(records)}, "
            f"contacts {sum(r['contacts'] for r in records)}, margins {rr:.3f} / {ro:.3f} / {fl:.3f} m, "
            f"connected {conn}, {s['outcome']} (goal error {s['goal_error']:.2f} m, shape error "
            f"{s['shape_error']:.3f}), {1e3 * wall / len(records):.1f} ms/epoch")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=seed_range, default=list(range(10)), help="e.g. 0-9 (default)")
    ap.add_argument("--n", type=int, default=8, help="robots (default 8)")
    ap.add_argument("--statics", type=int, default=4)
    ap.add_argument("--movers", type=int, default=3)
    ap.add_argument("--speed", type=float, default=0.9, help="the movers' speed, m/s (default 0.9)")
    ap.add_argument("--modes", default="lockstep,realtime")
    args = ap.parse_args(argv)
    logging.disable(logging.WARNING)
    for mode in args.modes.split(","):
        for seed in args.seeds:
            text = classes.flight(seed=seed, n=args.n, statics=args.statics, movers=args.movers,
                                  speed=args.speed, mode=mode)
            print(f"{mode:8s} flight(seed={seed}, n={args.n}): {run(text)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
