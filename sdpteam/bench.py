"""Benchmarks: reproducible random feasible teams and the epoch time of each formulation.

Numbers, not timed tests: ``sdpteam bench --sizes 10x5,30x10`` prints a table. The epoch time
is what the coordinator pays per epoch: linearization + build + solve + exact certificate
check (``Controller.step``), measured with ``time.perf_counter``.
"""

from __future__ import annotations

import gc
import json
import logging
import statistics
import time
from dataclasses import dataclass

import numpy as np

from coordinator import Controller, ControllerParams, Goal, Obstacles, RobotSpec, TeamState
from coordinator.formulations import FORMULATIONS

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Team:
    robots: tuple[RobotSpec, ...]
    state: TeamState
    obstacles: Obstacles
    shape: np.ndarray
    goal: Goal
    params: ControllerParams


def random_team(n: int, m: int, seed: int = 0) -> Team:
    """A feasible team of n robots and m obstacles (seeded).

    Robots sit on a jittered grid 1.2 m apart (proximity 0.3 m, radio range 3 m), obstacles
    (proximity 0.5 m, speed up to 0.5 m/s) at least 2 m from every robot around the team; the
    shape is a random perturbation of the grid and the goal lies 10 m away.
    """
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    grid = np.array([(i % side, i // side) for i in range(n)], float) * 1.2
    pos = grid + rng.uniform(-0.15, 0.15, grid.shape)
    lo, hi = pos.min(0) - 4, pos.max(0) + 4
    obs = []
    while len(obs) < m:
        c = rng.uniform(lo, hi)
        if np.linalg.norm(pos - c, axis=1).min() >= 2.0 and all(np.linalg.norm(c - o) > 1.2 for o in obs):
            obs.append(c)
    obs = np.array(obs).reshape(-1, 2)
    vel = rng.uniform(-0.5, 0.5, (m, 2))
    shape = grid + rng.uniform(-0.3, 0.3, grid.shape)
    ang = rng.uniform(-np.pi, np.pi)
    goal = pos.mean(0) + 10 * np.array([np.cos(ang), np.sin(ang)])
    robots = tuple(RobotSpec(f"r{i}", 1.0, 0.3, 3.0) for i in range(n))
    # the network sigmoid is sharp and centred well inside the range so that the gain rule
    # eps_N > n f_N(range) = n sigma(-14.4) leaves room below the team's lambda_2 (~1/n)
    params = ControllerParams(network_offset=1.2, network_gain=12.0, network_epsilon=0.1)
    from coordinator.graphs import fiedler, network_graph
    lam = fiedler(network_graph(pos, np.full(n, 3.0), 12.0, 1.2, 2 * n, 6.0).laplacian())
    params = ControllerParams(network_offset=1.2, network_gain=12.0,
                              network_epsilon=float(min(0.1, lam / 3)))
    return Team(robots, TeamState(pos), Obstacles(tuple(f"o{j}" for j in range(m)), obs, vel, [0.5] * m),
                shape, Goal(goal), params)


def bench_size(n: int, m: int, formulation: str, epochs: int = 10, seed: int = 0,
               dt: float = 0.1, budget: float = float("inf")) -> dict:
    """Run ``epochs`` closed-loop epochs (the team moves by its own commands, obstacles by
    their velocity) and return the row of the benchmark table. Stops early once ``budget``
    seconds are spent (the row's ``epochs`` says how many were timed)."""
    team = random_team(n, m, seed)
    ctrl = Controller(team.robots, team.shape, team.params, dt, goal=team.goal,
                      formulation=FORMULATIONS[formulation]())
    state, obs = team.state, team.obstacles
    times, iters, certified = [], [], 0
    start = time.perf_counter()
    for _ in range(epochs):
        if times and time.perf_counter() - start > budget:
            break
        t0 = time.perf_counter()
        r = ctrl.step(state, obs)
        times.append((time.perf_counter() - t0) * 1e3)
        iters.append(r.iterations)
        certified += r.certified
        state = TeamState(r.positions)
        obs = Obstacles(obs.ids, obs.predicted(dt), obs.velocities, obs.proximity)
    done = len(times)
    times.sort()
    return {
        "robots": n, "obstacles": m, "formulation": formulation,
        "median_ms": round(statistics.median(times), 2),
        "p90_ms": round(times[min(len(times) - 1, int(np.ceil(0.9 * len(times))) - 1)], 2),
        "iterations": round(statistics.median(iters), 1),
        "certified_fraction": certified / done,
        "epochs": done,
    }


def format_table(rows: list[dict]) -> str:
    head = ("robots", "obstacles", "formulation", "median_ms", "p90_ms", "iterations",
            "certified_fraction", "default")
    widths = (6, 9, 15, 9, 9, 10, 18, 7)
    lines = ["  ".join(f"{h:>{w}}" for h, w in zip(head, widths))]
    for r in rows:
        cells = ["-" if r.get(h) is None else str(r.get(h)) for h in head]
        lines.append("  ".join(f"{c:>{w}}" for c, w in zip(cells, widths))
                     + (f"  skipped: {r['skipped']}" if r.get("skipped") else ""))
    return "\n".join(lines)


DENSE_LIMIT_NODES = 50  # the dense forms past this many robots + obstacles take minutes


def skip_reason(formulation: str, n: int, m: int) -> str | None:
    if formulation in ("cvxpy_dense", "clarabel_dense") and n + m > DENSE_LIMIT_NODES:
        return (f"dense PSD cone of size {n + m - 1}: Clarabel's cost grows like (N^2/2)^3 "
                f"per iteration (30+10 takes ~1.5 s, 100+20 ~144 s an epoch; DESIGN.md 1.7)")
    return None


def run_bench(sizes: list[tuple[int, int]], formulations: list[str], epochs: int, seed: int,
              budget: float, progress=None) -> list[dict]:
    """Rows for every size and formulation (skipped ones carry a ``skipped`` reason)."""
    from coordinator.formulations import default_formulation

    rows = []
    for n, m in sizes:
        default = default_formulation(n + m, "none")
        for f in formulations:
            reason = skip_reason(f, n, m)
            if reason:
                row = {"robots": n, "obstacles": m, "formulation": f, "median_ms": None,
                       "p90_ms": None, "iterations": None, "certified_fraction": None,
                       "skipped": reason}
            else:
                gc.collect()  # the last row's garbage is not collected on this one's clock
                t0 = time.perf_counter()
                row = bench_size(n, m, f, epochs=epochs, seed=seed, budget=budget)
                row["skipped"] = None
                row["wall_s"] = round(time.perf_counter() - t0, 2)
            row["default"] = f == default
            rows.append(row)
            if progress:
                progress(row)
    return rows


def scaling_figure(rows: list[dict], path: str) -> None:
    """Epoch time against team size (robots + obstacles), log-log, one line per formulation."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.0, 4.2))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for f in sorted({r["formulation"] for r in rows}):
        pts = sorted((r["robots"] + r["obstacles"], r["median_ms"], r["p90_ms"]) for r in rows
                     if r["formulation"] == f and r["median_ms"] is not None)
        if not pts:
            continue
        x, med, p90 = (np.array(v, float) for v in zip(*pts))
        ax.plot(x, med, marker="o", label=f"{f} (median)")
        ax.fill_between(x, med, p90, alpha=0.15)
    for goal_nodes, goal_ms in ((15, 3.0), (120, 100.0), (1100, 2000.0)):
        ax.plot([goal_nodes], [goal_ms], marker="_", ms=18, color="tab:red")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("robots + obstacles")
    ax.set_ylabel("epoch time [ms]")
    ax.set_title("epoch time (linearize + build + solve + exact check) against team size\n"
                 "median, band to p90; red marks: the goals", fontsize=9)
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def parse_sizes(text: str) -> list[tuple[int, int]]:
    from sdpteam.errors import InvalidInput
    out = []
    for part in text.split(","):
        try:
            n, m = part.lower().split("x")
            out.append((int(n), int(m)))
        except ValueError:
            raise InvalidInput(f"--sizes: {part!r} is not ROBOTSxOBSTACLES (e.g. 10x5)") from None
        if out[-1][0] < 1 or out[-1][1] < 0:
            raise InvalidInput(f"--sizes: {part!r}: need at least one robot and no negative count")
    return out


def main(args) -> int:
    """``sdpteam bench``: print the table (or JSON rows) and optionally the figure."""
    import sys

    from coordinator.formulations import FORMULATIONS
    from sdpteam.errors import InvalidInput

    sizes = parse_sizes(args.sizes)
    if args.epochs < 1:
        raise InvalidInput(f"--epochs: need at least 1 epoch to time, got {args.epochs}")
    if not args.budget > 0:
        raise InvalidInput(f"--budget: need a positive number of seconds, got {args.budget}")
    forms = list(FORMULATIONS) if not args.formulations else args.formulations.split(",")
    unknown = [f for f in forms if f not in FORMULATIONS]
    if unknown:
        raise InvalidInput(f"--formulations: unknown {', '.join(unknown)}; known: {', '.join(FORMULATIONS)}")

    def progress(row):
        what = f"skipped ({row['skipped'][:40]}...)" if row["skipped"] else f"median {row['median_ms']} ms"
        print(f"  {row['robots']}x{row['obstacles']} {row['formulation']}: {what}", file=sys.stderr, flush=True)

    rows = run_bench(sizes, forms, args.epochs, args.seed, args.budget, progress)
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        print(format_table(rows))
    if args.figure:
        scaling_figure(rows, args.figure)
        print(f"figure: {args.figure}", file=sys.stderr)
    return 0
