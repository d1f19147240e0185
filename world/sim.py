"""Ground truth: robot integration, obstacle and target motion, and sensing (assumption A2).

Pure (no transport, no controller code). Positions in metres, headings in radians, time in
seconds. Robots are single integrators: q' = v, theta' = omega.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sdpteam.scenario import MoverConfig, Scenario


@dataclass(frozen=True)
class SensedObject:
    """What a robot perceives of one obstacle or target: position relative to the robot
    (world axes, m), velocity estimate (m/s), proximity tolerance (m; 0 for targets)."""

    id: str
    position: tuple[float, float]
    velocity: tuple[float, float]
    proximity: float


class Movers:
    """Obstacles or targets moving by their scenario motion model."""

    def __init__(self, configs: tuple[MoverConfig, ...]) -> None:
        self.configs = configs
        self.ids = tuple(c.id for c in configs)
        self.positions = np.array([c.position for c in configs], float).reshape(-1, 2)
        self.velocities = np.zeros_like(self.positions)
        self.proximity = np.array([c.proximity for c in configs], float)
        self._leg = [0] * len(configs)
        self._update_velocities(np.zeros((0, 2)))

    def _update_velocities(self, robots: np.ndarray) -> None:
        for k, c in enumerate(self.configs):
            if c.motion == "static":
                v = np.zeros(2)
            elif c.motion == "constant":
                v = np.array(c.velocity, float)
            elif c.motion == "waypoints":
                v = np.zeros(2)
                while self._leg[k] < len(c.path):
                    delta = np.array(c.path[self._leg[k]]) - self.positions[k]
                    dist = float(np.linalg.norm(delta))
                    if dist > 1e-9:
                        v = delta / dist * c.speed
                        break
                    self._leg[k] += 1
                    if self._leg[k] == len(c.path) and c.loop:
                        self._leg[k] = 0
            else:  # adversarial: toward the nearest robot
                v = np.zeros(2)
                if len(robots):
                    delta = robots - self.positions[k]
                    d = np.linalg.norm(delta, axis=1)
                    j = int(np.argmin(d))
                    if d[j] > 1e-9:
                        v = delta[j] / d[j] * c.speed
            self.velocities[k] = v

    def advance(self, dt: float, robots: np.ndarray) -> None:
        """Move every mover by dt seconds (waypoint legs end exactly on their waypoint)."""
        self._update_velocities(robots)
        for k, c in enumerate(self.configs):
            step = self.velocities[k] * dt
            if c.motion == "waypoints" and self._leg[k] < len(c.path):
                target = np.array(c.path[self._leg[k]])
                remaining = float(np.linalg.norm(target - self.positions[k]))
                if np.linalg.norm(step) >= remaining:
                    self.positions[k] = target
                    self._leg[k] += 1
                    if self._leg[k] == len(c.path) and c.loop:
                        self._leg[k] = 0
                    continue
            self.positions[k] += step
        self._update_velocities(robots)


class World:
    """The simulated world of a scenario.

    ``apply(i, velocity, turn_rate)`` sets robot i's applied command (held until changed);
    ``advance(dt)`` integrates everything over dt in ``substeps`` steps.
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.robot_ids = scenario.robot_ids
        self.poses = np.array([[*r.position, r.heading] for r in scenario.robots], float)
        self.sensing_radius = np.array([r.sensing_radius for r in scenario.robots], float)
        self.applied_velocity = np.zeros((len(self.robot_ids), 2))
        self.applied_turn = np.zeros(len(self.robot_ids))
        self.obstacles = Movers(scenario.obstacles)
        self.targets = Movers(scenario.targets)
        self.t = 0.0
        self.substeps = scenario.world.substeps
        for movers in (self.obstacles, self.targets):  # adversaries aim at the robots from t = 0
            movers._update_velocities(self.poses[:, :2])

    def index(self, robot_id: str) -> int:
        return self.robot_ids.index(robot_id)

    def apply(self, i: int, velocity, turn_rate: float) -> None:
        self.applied_velocity[i] = velocity
        self.applied_turn[i] = turn_rate

    def advance(self, dt: float, on_substep=None) -> None:
        """Integrate over dt. ``on_substep(world)`` is called after every substep (the audit
        runs there, so contacts between epochs are not missed)."""
        h = dt / self.substeps
        for _ in range(self.substeps):
            self.poses[:, :2] += self.applied_velocity * h
            self.poses[:, 2] = (self.poses[:, 2] + self.applied_turn * h + np.pi) % (2 * np.pi) - np.pi
            self.obstacles.advance(h, self.poses[:, :2])
            self.targets.advance(h, self.poses[:, :2])
            self.t += h
            if on_substep is not None:
                on_substep(self)

    def sense(self, i: int) -> tuple[list[SensedObject], list[SensedObject]]:
        """Obstacles and targets within robot i's sensing radius (A2), relative to it."""
        here = self.poses[i, :2]
        out = []
        for movers in (self.obstacles, self.targets):
            found = []
            if len(movers.ids):
                rel = movers.positions - here
                d = np.linalg.norm(rel, axis=1)
                for k in np.flatnonzero(d <= self.sensing_radius[i]):
                    found.append(SensedObject(
                        movers.ids[k], (float(rel[k, 0]), float(rel[k, 1])),
                        (float(movers.velocities[k, 0]), float(movers.velocities[k, 1])),
                        float(movers.proximity[k]),
                    ))
            out.append(found)
        return out[0], out[1]

    def snapshot(self) -> dict:
        """Ground truth for the run log."""
        return {
            "t": round(self.t, 9),
            "robots": self.poses.round(6).tolist(),
            "obstacles": self.obstacles.positions.round(6).tolist(),
            "targets": self.targets.positions.round(6).tolist(),
        }
