"""Benchmarks: reproducible random feasible teams and the epoch time of each formulation.

Numbers, not timed tests: ``sdpteam bench --sizes 10x5,30x10`` prints a table. The epoch time
is what the coordinator pays per epoch: linearization + build + solve + exact certificate
check (``Controller.step``), measured with ``time.perf_counter``.
"""

from __future__ import annotations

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
    params = ControllerParams(network_offset=0.8, network_gain=6.0,
                              network_epsilon=max(0.1, 1.01 * n / (1 + np.exp(4.8))))
    return Team(robots, TeamState(pos), Obstacles(tuple(f"o{j}" for j in range(m)), obs, vel, [0.5] * m),
                shape, Goal(goal), params)


def bench_size(n: int, m: int, formulation: str, epochs: int = 10, seed: int = 0,
               dt: float = 0.1) -> dict:
    """Run ``epochs`` closed-loop epochs (the team moves by its own commands, obstacles by
    their velocity) and return the row of the benchmark table."""
    team = random_team(n, m, seed)
    ctrl = Controller(team.robots, team.shape, team.params, dt, goal=team.goal,
                      formulation=FORMULATIONS[formulation]())
    state, obs = team.state, team.obstacles
    times, iters, certified = [], [], 0
    for _ in range(epochs):
        t0 = time.perf_counter()
        r = ctrl.step(state, obs)
        times.append((time.perf_counter() - t0) * 1e3)
        iters.append(r.iterations)
        certified += r.certified
        state = TeamState(r.positions)
        obs = Obstacles(obs.ids, obs.predicted(dt), obs.velocities, obs.proximity)
    times.sort()
    return {
        "robots": n, "obstacles": m, "formulation": formulation,
        "median_ms": round(statistics.median(times), 2),
        "p90_ms": round(times[min(len(times) - 1, int(np.ceil(0.9 * len(times))) - 1)], 2),
        "iterations": round(statistics.median(iters), 1),
        "certified_fraction": certified / epochs,
    }


def format_table(rows: list[dict]) -> str:
    head = ("robots", "obstacles", "formulation", "median_ms", "p90_ms", "iterations", "certified_fraction")
    lines = ["  ".join(f"{h:>12}" for h in head)]
    for r in rows:
        lines.append("  ".join(f"{str(r.get(h, '')):>12}" for h in head)
                     + (f"  skipped: {r['skipped']}" if r.get("skipped") else ""))
    return "\n".join(lines)
