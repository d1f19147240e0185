"""The pure logic of one robot agent: command acceptance, limits and the watchdog.

No transport here: the node feeds it decoded commands and the current time (seconds, any
monotonic clock), and asks it what to apply.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AppliedCommand:
    """What the robot does now: velocity (vx, vy) m/s, turn rate rad/s, and why:
    'command' (as commanded), 'limit' (clipped to the robot's limits), 'watchdog' (stopped:
    no fresh command), 'idle' (no command yet)."""

    velocity: tuple[float, float]
    turn_rate: float
    reason: str
    epoch: int
    seq: int


class AgentCore:
    """Accepts commands in order, applies them within the robot's own limits, and stops the
    robot when commands go stale.

    max_speed m/s, max_turn_rate rad/s, watchdog seconds.
    """

    def __init__(self, robot_id: str, max_speed: float, max_turn_rate: float, watchdog: float) -> None:
        if not watchdog > 0:
            raise ValueError("watchdog must be > 0 seconds")
        self.robot_id = robot_id
        self.max_speed = float(max_speed)
        self.max_turn_rate = float(max_turn_rate)
        self.watchdog = float(watchdog)
        self.last_epoch = -1
        self.last_seq = -1
        self.last_time: float | None = None
        self.velocity = (0.0, 0.0)
        self.turn_rate = 0.0
        self.dropped = {"stale": 0, "wrong_robot": 0, "invalid": 0}

    def on_command(self, robot: str, epoch: int, seq: int, velocity, turn_rate: float,
                   now: float) -> str:
        """Offer a command. Returns 'accepted', or why it was dropped: 'wrong_robot',
        'stale' (epoch or sequence not newer than the last accepted), 'invalid' (non-finite)."""
        if robot != self.robot_id:
            self.dropped["wrong_robot"] += 1
            return "wrong_robot"
        if seq <= self.last_seq or epoch < self.last_epoch:
            self.dropped["stale"] += 1
            return "stale"
        vx, vy = float(velocity[0]), float(velocity[1])
        w = float(turn_rate)
        if not all(math.isfinite(v) for v in (vx, vy, w)):
            self.dropped["invalid"] += 1
            return "invalid"
        self.last_epoch, self.last_seq, self.last_time = epoch, seq, now
        self.velocity, self.turn_rate = (vx, vy), w
        return "accepted"

    def applied(self, now: float) -> AppliedCommand:
        """The command to apply at time ``now``."""
        if self.last_time is None:
            return AppliedCommand((0.0, 0.0), 0.0, "idle", self.last_epoch, self.last_seq)
        if now - self.last_time > self.watchdog:
            return AppliedCommand((0.0, 0.0), 0.0, "watchdog", self.last_epoch, self.last_seq)
        v = np.array(self.velocity)
        reason = "command"
        speed = float(np.linalg.norm(v))
        if speed > self.max_speed:
            v = v * (self.max_speed / speed)
            reason = "limit"
        w = self.turn_rate
        if abs(w) > self.max_turn_rate:
            w = math.copysign(self.max_turn_rate, w)
            reason = "limit"
        return AppliedCommand((float(v[0]), float(v[1])), float(w), reason, self.last_epoch, self.last_seq)
