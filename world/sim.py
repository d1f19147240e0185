"""Ground truth: robot integration, obstacle and target motion, and sensing (assumption A2).

Pure (no transport, no controller code). Positions in metres, headings in radians, time in
seconds. Holonomic robots are single integrators: q' = v, theta' = omega; unicycles drive
forward along their heading: q' = v e(theta), theta' = omega (World.wheels). A 3-D team's
positions are (x, y, z), z up; its robots are holonomic (q' = v in space). A pose is the
position followed by the heading: (x, y, theta) or (x, y, z, theta).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sdpteam.errors import InvalidInput
from sdpteam.scenario import MoverConfig, Scenario


@dataclass(frozen=True)
class SensedObject:
    """What a robot perceives of one obstacle or target: position relative to the robot
    (world axes, m), velocity estimate (m/s), proximity tolerance (m; 0 for targets), and
    its declared motion bounds max_speed (m/s) and max_accel (m/s^2, inf: none)."""

    id: str
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    proximity: float
    max_speed: float
    max_accel: float


class Movers:
    """Obstacles or targets moving by their scenario motion model, within their declared
    bounds.

    Every substep each mover's motion model names a desired velocity (static: 0; constant:
    its velocity; waypoints: toward the current waypoint at its speed, braking to stop at a
    final one; adversarial: toward the nearest robot at its speed). The world then enforces
    the declared bounds, whatever the model asks: the desired velocity is capped at
    max_speed and the velocity moves toward it by at most max_accel * h. Within a substep the
    acceleration is constant (position += h (v_old + v_new) / 2), so the speed never exceeds
    max_speed and the acceleration never exceeds max_accel at any instant; with no
    acceleration bound (inf) the velocity changes at the substep's start. ``velocities`` are
    the true current velocities, which sensing reports.
    """

    def __init__(self, configs: tuple[MoverConfig, ...], dim: int = 2) -> None:
        self.configs = configs
        self.ids = tuple(c.id for c in configs)
        self.dim = dim
        # pragma: no mutate start (the configs hold floats; start() sets the velocities first)
        self.positions = np.array([c.position for c in configs], float).reshape(-1, dim)
        self.velocities = np.zeros_like(self.positions)
        self.proximity = np.array([c.proximity for c in configs], float)
        self.max_speed = np.array([c.max_speed for c in configs], float)
        self.max_accel = np.array([c.max_accel for c in configs], float)
        # pragma: no mutate end
        self._leg = [0] * len(configs)

    def start(self, robots: np.ndarray, h: float) -> None:
        """The initial velocities: what each motion model asks for at t = 0 (capped)."""
        self.velocities = self._capped(self._desired(robots, h))

    def _capped(self, v: np.ndarray) -> np.ndarray:
        speed = np.sqrt((v * v).sum(axis=1))
        over = speed > self.max_speed
        out = v.copy()
        out[over] *= (self.max_speed[over] / speed[over])[:, None]
        return out

    def _desired(self, robots: np.ndarray, h: float) -> np.ndarray:
        out = np.zeros_like(self.positions)
        for k, c in enumerate(self.configs):
            if c.motion == "constant":
                out[k] = c.velocity
            elif c.motion == "waypoints":
                out[k] = self._toward_waypoint(k, c, h)
            elif c.motion == "adversarial" and len(robots):
                delta = robots - self.positions[k]
                d = np.linalg.norm(delta, axis=1)
                j = int(np.argmin(d))
                if d[j] > 1e-9:  # pragma: no mutate (> vs >= at a 1e-9 guard)
                    out[k] = delta[j] / d[j] * min(c.speed, d[j] / h)
        return out

    def _toward_waypoint(self, k: int, c: MoverConfig, h: float) -> np.ndarray:
        """Toward the current leg's waypoint. A leg ends when the waypoint is within one
        substep's travel (with a finite acceleration bound the mover then turns along a
        curve); the last waypoint of an open path is approached braking so that the
        acceleration bound can stop the mover on it. A loop with every waypoint within
        capture of the mover (a loop smaller than one substep's travel) leaves it at rest."""
        accel = self.max_accel[k]
        for _ in range(len(c.path)):  # each leg at most once per substep
            if self._leg[k] >= len(c.path):
                break
            delta = np.array(c.path[self._leg[k]]) - self.positions[k]
            dist = float(np.linalg.norm(delta))
            last = self._leg[k] == len(c.path) - 1 and not c.loop
            capture = 1e-9 if (last or not np.isfinite(accel)) else c.speed * h
            if dist > capture:  # pragma: no mutate (> vs >= at the capture distance)
                speed = min(c.speed, dist / h)
                if last and np.isfinite(accel):
                    # Brake at b = half the bound (the other half turns the velocity onto
                    # the leg): the largest v_new whose stopping distance v_new^2 / 2b is
                    # what remains after this substep's trapezoidal travel
                    # h (v_old + v_new) / 2, so the mover stops on the waypoint.
                    b = 0.5 * accel
                    along = float(self.velocities[k] @ delta) / dist
                    rest = max(0.0, dist - 0.5 * h * along)
                    speed = min(speed, float(np.sqrt((0.5 * b * h) ** 2 + 2.0 * b * rest) - 0.5 * b * h))
                return delta / dist * speed
            self._leg[k] += 1
            if self._leg[k] == len(c.path) and c.loop:
                self._leg[k] = 0
        return np.zeros(self.dim)

    def advance(self, h: float, robots: np.ndarray) -> None:
        """Move every mover by one substep of h seconds within its bounds."""
        if not len(self.ids):
            return
        want = self._capped(self._desired(robots, h))
        old = self.velocities
        change = want - old
        size = np.sqrt((change * change).sum(axis=1))
        cap = self.max_accel * h
        over = size > cap
        change[over] *= (cap[over] / size[over])[:, None]
        new = old + change
        finite = np.isfinite(self.max_accel)[:, None]
        self.positions += h * np.where(finite, 0.5 * (old + new), new)
        self.velocities = new


@dataclass(frozen=True)
class Window:
    """One command as a robot's drive executes it: velocity (m/s) and turn rate (rad/s) over
    the world-time window [start, end) (s), for the coordinator's epoch ``epoch``. reason:
    'command' (as commanded), 'limit' (clipped to the robot's physical limits), 'late'
    (the command missed its window: the robot holds, velocity 0) or 'continue' (the
    contingency of an earlier command: that command again, until a command for this epoch
    arrives in time)."""

    epoch: int
    start: float
    end: float
    velocity: tuple[float, ...]  # (vx, vy) or, in a 3-D world, (vx, vy, vz)
    turn_rate: float
    reason: str


class World:
    """The simulated world of a scenario.

    Each robot's drive executes the command windows it was given (``schedule``), exactly over
    their world-time windows, and holds (zero velocity) where it has none: before the first
    command, after a late one, and once its agent is gone and its last window has run out
    (a lost robot's drive finishes what it was told, then stops). Commands beyond the robot's
    physical speed and turn limits are clipped ('limit'): the world trusts physics, not
    agents. ``advance(dt)`` integrates everything over dt in ``substeps`` steps; the tick
    counter keeps world time exact (t = tick * dt at epoch boundaries).
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario  # pragma: no mutate (kept for callers; the world reads its fields)
        self.robot_ids = scenario.robot_ids
        self.dim = scenario.dim  # 2 or 3: each pose is (*position, heading)
        self.poses = np.array([[*r.position, r.heading] for r in scenario.robots], float)  # pragma: no mutate (floats)
        # pragma: no mutate start (the scenario holds floats)
        self.sensing_radius = np.array([r.sensing_radius for r in scenario.robots], float)
        self.max_speed = np.array([r.max_speed for r in scenario.robots], float)
        # pragma: no mutate end
        self.max_turn = np.array([r.max_turn_rate for r in scenario.robots], float)  # pragma: no mutate (floats)
        # unicycles (differential drive): the pose is the axle's centre; the drive moves the
        # point axle_offset ahead of it at each window's velocity (World.wheels)
        self.unicycle = np.array([r.unicycle for r in scenario.robots], bool)
        self.ahead = np.array([r.axle_offset for r in scenario.robots], float)
        self.point_speed = np.array([r.point_speed for r in scenario.robots], float)
        self.drives: list[list[Window]] = [[] for _ in self.robot_ids]
        self.obstacles = Movers(scenario.obstacles, self.dim)
        self.targets = Movers(scenario.targets, self.dim)
        self.t = 0.0
        self.tick = 0
        self.substeps = scenario.world.substeps
        for movers in (self.obstacles, self.targets):  # adversaries aim at the robots from t = 0
            movers.start(self.positions, scenario.dt / self.substeps)

    @property
    def positions(self) -> np.ndarray:
        """The robots' positions (n, dim), a view of the poses."""
        return self.poses[:, : self.dim]

    def index(self, robot_id: str) -> int:
        return self.robot_ids.index(robot_id)

    def schedule(self, i: int, window: Window) -> Window:
        """Give robot i's drive a command window (replacing one of the same epoch); returns
        the window as the drive will execute it (clipped to the robot's limits, and started
        no earlier than now: a window that arrives after its start runs only from now and
        counts as 'late'). A velocity of another dimension than the world's is refused
        (InvalidInput), nothing scheduled."""
        if len(window.velocity) != self.dim:
            raise InvalidInput(f"robot {self.robot_ids[i]}: a velocity of {len(window.velocity)} "
                               f"components for a {self.dim}-D world")
        vel = np.array(window.velocity, float)
        w = window.turn_rate
        reason = window.reason
        speed = math.hypot(*vel)  # (no overflow for a huge finite velocity)
        # a unicycle's window gives its controlled point's velocity, within the speed its
        # wheels can give that point in every direction; its turn rate follows from it
        top, turn = ((self.point_speed[i], 0.0) if self.unicycle[i]
                     else (self.max_speed[i], self.max_turn[i]))
        if speed > top:
            vel *= top / speed
            reason = "limit" if reason == "command" else reason
        if abs(w) > turn:
            w = float(np.copysign(turn, w))
            reason = "limit" if reason == "command" else reason
        start = window.start
        if start < self.t - 1e-9 and reason != "late":  # pragma: no mutate (> vs >= at a 1e-9 rounding guard)
            start, reason = self.t, "late"
        win = Window(window.epoch, start, window.end, tuple(float(v) for v in vel), float(w), reason)
        keep = [x for x in self.drives[i] if x.epoch != win.epoch and x.end > self.t - 1e-9]  # pragma: no mutate (> vs >= at a 1e-9 rounding guard)
        keep.append(win)
        keep.sort(key=lambda x: x.start)
        self.drives[i] = keep
        return win

    def drive_at(self, i: int, t: float) -> Window | None:
        """The window robot i's drive executes at world time t, or None (holding): of the
        windows covering t, the newest epoch's (see segments)."""
        cover = [w for w in self.drives[i] if w.start <= t + 1e-12 < w.end]  # pragma: no mutate (< vs <= at a 1e-12 s tolerance)
        return max(cover, key=lambda w: w.epoch) if cover else None

    def segments(self, i: int, a: float, b: float) -> list[tuple[float, float, Window]]:
        """What robot i's drive executes over [a, b): (start, end, window) in time order.
        A drive does one thing at a time: where windows of several epochs overlap (a forged
        or malformed schedule; commands of one coordinator never overlap), only the newest
        epoch's runs, so the robot never moves at two windows' velocities at once."""
        drive = [w for w in self.drives[i] if w.end > a and w.start < b]
        if len(drive) == 1:
            w = drive[0]
            return [(max(a, w.start), min(b, w.end), w)]
        cuts = sorted({a, b} | {t for w in drive for t in (w.start, w.end) if a < t < b})
        out = []
        for lo, hi in zip(cuts, cuts[1:]):
            cover = [w for w in drive if w.start <= lo and hi <= w.end]
            if cover:
                out.append((lo, hi, max(cover, key=lambda w: w.epoch)))
        return out

    def executed(self, i: int, a: float, b: float) -> list[tuple[int, str, float]]:
        """The windows robot i's drive executed over [a, b): (epoch, reason, seconds)."""
        ran: dict[int, list] = {}
        for lo, hi, w in self.segments(i, a, b):
            if hi - lo > 1e-12:  # pragma: no mutate (> vs >= at a 1e-9 rounding guard)
                got = ran.setdefault(id(w), [w.epoch, w.reason, 0.0])
                got[2] += hi - lo
        return [tuple(v) for v in ran.values()]

    def wheels(self, i: int, velocity, heading: float) -> tuple[float, float]:
        """The forward speed (m/s) and turn rate (rad/s) unicycle i's drive gives its wheels
        at heading ``heading`` to move its controlled point at ``velocity``: v = u . e,
        w = u . e_perp / axle_offset (the near-identity map). Within the robot's limits for
        any |u| <= point_speed: |v| <= |u| <= max_speed, |w| <= |u| / l <= max_turn_rate."""
        c, s_ = math.cos(heading), math.sin(heading)
        u0, u1 = velocity
        return u0 * c + u1 * s_, (-u0 * s_ + u1 * c) / self.ahead[i]

    def _drive_unicycle(self, i: int, a: float, b: float) -> None:
        """Integrate unicycle i over [a, b), window by window, exactly. Its drive applies
        the map of :meth:`wheels` continuously, so its controlled point moves at the window's
        velocity u exactly, and the heading turns toward u: with delta = theta - angle(u),
        delta' = -(|u| / l) sin delta, i.e. tan(delta / 2) decays as exp(-|u| t / l)."""
        x, y, th = self.poses[i]
        l = self.ahead[i]
        for lo, hi, w in self.segments(i, a, b):
            speed = math.hypot(*w.velocity)
            if hi - lo <= 0 or speed == 0:  # pragma: no mutate (a zero overlap moves nothing)
                continue
            tau = hi - lo
            px, py = x + l * math.cos(th) + w.velocity[0] * tau, y + l * math.sin(th) + w.velocity[1] * tau
            phi = math.atan2(w.velocity[1], w.velocity[0])
            delta = (th - phi + math.pi) % (2 * math.pi) - math.pi
            delta = 2 * math.atan(math.tan(delta / 2) * math.exp(-speed * tau / l))
            th = phi + delta
            x, y = px - l * math.cos(th), py - l * math.sin(th)
        self.poses[i] = (x, y, (th + math.pi) % (2 * math.pi) - math.pi)

    def _displacement(self, a: float, b: float) -> tuple[np.ndarray, np.ndarray]:
        """Every holonomic robot's displacement (n, dim) and heading change (n,) over [a, b)
        (0 for unicycles, which _drive_unicycle integrates)."""
        dq = np.zeros((len(self.robot_ids), self.dim))
        dth = np.zeros(len(self.robot_ids))
        for i in range(len(self.drives)):
            if self.unicycle[i]:
                continue
            for lo, hi, w in self.segments(i, a, b):
                overlap = hi - lo
                if overlap > 0:  # pragma: no mutate (a zero overlap adds zero)
                    dq[i] += np.asarray(w.velocity) * overlap
                    dth[i] += w.turn_rate * overlap
        return dq, dth

    def advance(self, dt: float, on_substep=None) -> None:
        """Integrate one epoch of dt seconds. ``on_substep(world)`` is called after every
        substep (the audit runs there, so contacts between epochs are not missed)."""
        h = dt / self.substeps
        t0 = self.tick * dt
        for m in range(self.substeps):
            a, b = t0 + m * h, t0 + (m + 1) * h
            dq, dth = self._displacement(a, b)
            D = self.dim
            self.poses[:, :D] += dq
            self.poses[:, D] = (self.poses[:, D] + dth + np.pi) % (2 * np.pi) - np.pi  # pragma: no mutate (+pi and -pi wrap alike)
            for i in np.flatnonzero(self.unicycle):
                self._drive_unicycle(int(i), a, b)
            self.obstacles.advance(h, self.positions)
            self.targets.advance(h, self.positions)
            self.t = b  # pragma: no mutate (set exactly from the tick after the loop)
            if on_substep is not None:
                on_substep(self)
        self.tick += 1
        self.t = self.tick * dt

    def sense(self, i: int) -> tuple[list[SensedObject], list[SensedObject]]:
        """Obstacles and targets within robot i's sensing radius (A2), relative to it, with
        their declared motion bounds."""
        here = self.positions[i]
        out = []
        for movers in (self.obstacles, self.targets):
            found = []
            if len(movers.ids):
                rel = movers.positions - here
                d = np.linalg.norm(rel, axis=1)
                for k in np.flatnonzero(d <= self.sensing_radius[i]):
                    found.append(SensedObject(
                        movers.ids[k], tuple(float(v) for v in rel[k]),
                        tuple(float(v) for v in movers.velocities[k]),
                        float(movers.proximity[k]), float(movers.max_speed[k]),
                        float(movers.max_accel[k]),
                    ))
            out.append(found)
        return out[0], out[1]

    def snapshot(self) -> dict:
        """Ground truth for the run log."""
        return {
            "t": round(self.t, 9),
            "robots": self.poses.round(6).tolist(),
            "obstacles": self.obstacles.positions.round(6).tolist(),
            "targets": self.targets.positions.round(6).tolist(),  # pragma: no mutate (log precision)
        }
