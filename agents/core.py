"""The pure logic of one robot agent: command acceptance, windows, limits and the watchdog.

No transport here: the node feeds it decoded observations and commands and the current time
(seconds, any monotonic clock), and publishes what it returns.

Every command is valid for a world-time window [start, end) (the epoch's observation time
plus the latency allowance, and dt more). The agent accepts a command only if it is for an
epoch next to the world tick it last observed (one before to one after: no counter far
ahead can lock the coordinator out), from the coordinator term it follows or a newer one
at most TERM_WINDOW above it, newer than the last one it accepted within that term (epoch,
then sequence number), and arrives before its window starts; it hands it to the robot's drive, which executes it exactly over the window and holds
outside every window. A command that arrives after its window has started is refused as
'late': the robot holds for that window (and the agent says so, so the world records it).

World time: in lockstep the world waits for the team, so no command is late; world time is
the time of the latest observation. In real time the agent estimates it from its own clock: the offset
between its clock and world time is the smallest difference seen between an observation's
arrival and its time stamp (the fastest delivery), so the estimate never runs ahead of the
world by more than the transport jitter it has already seen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sdpteam.protocol import TERM_WINDOW


@dataclass(frozen=True)
class AppliedCommand:
    """What the agent hands the drive: velocity (vx, vy[, vz]) m/s and turn rate rad/s over the
    world-time window [window_start, window_end) s, and why: 'command' (as commanded),
    'limit' (clipped to the robot's limits), 'late' (refused: the drive runs the previous
    command's contingency for the window) or 'watchdog' (stopped: no fresh command).
    latency: seconds from the command's observation to its arrival, by the agent's world
    clock. then, then_windows: the command's contingency for the next windows ('hold' or
    'continue', and for how many windows: messages.Command.then and then_windows)."""

    velocity: tuple[float, ...]
    turn_rate: float
    reason: str
    epoch: int
    seq: int
    window_start: float
    window_end: float
    latency: float
    then: str = "hold"
    then_windows: int = 0  # windows the contingency continues the command (0 with 'hold')




class AgentCore:
    """Accepts commands in order and in time, applies them within the robot's own limits,
    and stops the robot when commands go stale.

    max_speed m/s, max_turn_rate rad/s, watchdog seconds; realtime: estimate world time
    from the own clock (module docstring) instead of taking the latest observation's. dim:
    the team's dimension (2, or 3: velocities (vx, vy, vz)); a command of another is invalid.
    """

    def __init__(self, robot_id: str, max_speed: float, max_turn_rate: float, watchdog: float,
                 realtime: bool = False, dim: int = 2) -> None:
        if not watchdog > 0:
            raise ValueError("watchdog must be > 0 seconds")
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim!r}")
        self.dim = dim
        self.robot_id = robot_id
        self.max_speed = float(max_speed)
        self.max_turn_rate = float(max_turn_rate)
        self.watchdog = float(watchdog)
        self.realtime = bool(realtime)
        # nothing accepted yet: any value below 0 is the same (epochs and seqs are >= 0)
        self.last_epoch = -1  # pragma: no mutate
        self.last_seq = -1  # pragma: no mutate
        self.last_time: float | None = None
        self._offset: float | None = None  # own clock - world time (real time)
        self._world_t: float | None = None  # latest observation's time (lockstep)
        self._stopped_for: int | None = None  # pragma: no mutate (seq whose watchdog stop was announced; any non-seq sentinel)
        self.tick: int | None = None  # the latest world tick observed
        self.term = 0  # the coordinator term followed (0: none yet)  # pragma: no mutate (terms start at 1)
        self.dropped = {"stale": 0, "wrong_robot": 0, "invalid": 0, "late": 0, "out_of_window": 0}
        self.latencies: list[float] = []

    def on_observation(self, t: float, now: float, tick: int | None = None) -> None:
        """An observation of world time ``t`` (world tick ``tick``) arrived at own time ``now``."""
        if tick is not None:
            self.tick = tick if self.tick is None else max(self.tick, tick)
        self._world_t = t if self._world_t is None else max(self._world_t, t)
        off = now - t
        self._offset = off if self._offset is None else min(self._offset, off)

    def world_time(self, now: float) -> float | None:
        """The agent's estimate of world time at own time ``now`` (None before any
        observation)."""
        if self.realtime:
            return None if self._offset is None else now - self._offset
        return self._world_t

    def on_command(self, robot: str, epoch: int, seq: int, velocity, turn_rate: float,
                   t: float, window: tuple[float, float], now: float, term: int = 1,  # pragma: no mutate (callers pass the term)
                   then: str = "hold", then_windows: int = 1) -> tuple[str, AppliedCommand | None]:
        """Offer a command of coordinator term ``term`` computed from the observation of world
        time ``t``. Returns (verdict, what to hand the drive): 'accepted' with the window's
        command, 'late' with a hold for the window, or 'wrong_robot', 'out_of_window' (no
        observation yet, an epoch not next to the observed tick, or a term more than
        TERM_WINDOW above the one followed), 'stale' (an older term, or within the term not
        newer than the last accepted), 'invalid' (non-finite, or a window that does not
        follow its observation) with None."""
        if robot != self.robot_id:
            self.dropped["wrong_robot"] += 1
            return "wrong_robot", None
        if (self.tick is None or not self.tick - 1 <= epoch <= self.tick + 1
                or term > self.term + TERM_WINDOW):
            self.dropped["out_of_window"] += 1
            return "out_of_window", None
        if term < self.term or (term == self.term and (epoch, seq) <= (self.last_epoch, self.last_seq)):
            self.dropped["stale"] += 1
            return "stale", None
        if len(velocity) != self.dim:
            self.dropped["invalid"] += 1
            return "invalid", None
        vel = tuple(float(v) for v in velocity)
        w = float(turn_rate)
        start, end = float(window[0]), float(window[1])
        if (not all(math.isfinite(v) for v in (*vel, w, t, start, end))
                or not t <= start < end):
            self.dropped["invalid"] += 1
            return "invalid", None
        world_now = self.world_time(now)
        latency = max(0.0, world_now - t) if world_now is not None else 0.0
        self.term, self.last_epoch, self.last_seq = term, epoch, seq
        # lockstep: the world waits for the team, so nothing is late in world time
        late = self.realtime and (world_now is None or world_now > start + 1e-12)  # pragma: no mutate (> vs >= at a 1e-12 s tolerance)
        if late:
            self.dropped["late"] += 1
            return "late", AppliedCommand((0.0,) * self.dim, 0.0, "late", epoch, seq, start, end, latency)
        self.last_time = now
        self.latencies.append(latency)
        v = np.array(vel)
        reason = "command"
        speed = float(np.linalg.norm(v))
        if speed > self.max_speed:
            v = v * (self.max_speed / speed)
            reason = "limit"
        if abs(w) > self.max_turn_rate:
            w = math.copysign(self.max_turn_rate, w)
            reason = "limit"
        return "accepted", AppliedCommand(tuple(float(x) for x in v), float(w), reason, epoch, seq,
                                          start, end, latency, then,
                                          then_windows if then == "continue" else 0)

    def watchdog_stop(self, now: float) -> AppliedCommand | None:
        """A stop to hand the drive when the last accepted command is older than the
        watchdog (once per command), else None. Its window starts now (world time)."""
        if self.last_time is None or now - self.last_time <= self.watchdog:
            return None
        if self._stopped_for == self.last_seq:
            return None
        self._stopped_for = self.last_seq
        t = self.world_time(now) or 0.0
        return AppliedCommand((0.0,) * self.dim, 0.0, "watchdog", max(self.last_epoch, 0),
                              max(self.last_seq, 0), t, t + self.watchdog, 0.0)
