"""Seeded scenario classes that stress safety in a dynamic world (issue 8's classes).

Each function returns the TOML text of a valid scenario (``sdpteam check`` accepts it):

- :func:`chase`: a team driving to its goal past obstacles that chase the nearest robot at a
  fraction of the robots' speed, starting on the goal's side (no encirclement);
- :func:`cross`: obstacles crossing the team's path, possibly faster than the robots;
- :func:`head_on`: two rows of robots that swap places, meeting head-on;
- :func:`irregular`: a large team in an irregular shape (a star or random points) through
  static obstacles and crossers;
- :func:`patrol`: obstacles that patrol turning waypoint paths across the team's route;
- :func:`lattice`: an n x n lattice with static and crossing obstacles (large teams, real
  time);
- :func:`gap`: a block of robots meets a wall with one gap (issue 10: liveness);
- :func:`cup`: a cup of static obstacles opens toward the team, the waypoint behind it;
- :func:`enclosed`: the waypoint inside a closed ring of obstacles (truly blocked);
- :func:`corridor`: a block of robots must enter a long narrow corridor through a wall,
  or go round the wall's end;
- :func:`ring_swap`: robots on a circle each drive to the point opposite, all meeting in
  the middle;
- :func:`track`: four robots with directional sensors cage a target faster than they are
  that turns, then stops;
- :func:`flight`: a 3-D team in layers flies to a waypoint at another height above a floor,
  through static obstacles at random heights and movers in random 3-D directions (issue
  13: 3-D teams).

``mode`` is "lockstep" or "realtime"; the same classes are used by the tests, by
``scenarios/generate_classes.py`` for the bundled examples, and can be used by anyone who
wants more instances: every parameter is an argument.
"""

from __future__ import annotations

import math

import numpy as np

_HEAD = """# {title}
# Written by sdpteam.classes.{fn}({args}).
[scenario]
name = "{name}"
dt = {dt}
epochs = {epochs}
seed = {seed}
goal_tolerance = 1.0

[controller]
objective = "none"
orientation = {orientation}
shape_gain = {shape_gain}
goal_gain = 2.0
smoothing_gain = 0.01
proximity_gain = 10.0
network_gain = {network_gain}
network_offset = {network_offset}
network_epsilon = {network_epsilon}

[world]
mode = "{mode}"
substeps = 4

[agent]
watchdog = 1.0

[goal]
waypoint = [{gx:.3f}, {gy:.3f}]

[robot_defaults]
max_speed = {speed}
proximity = 0.3
comm_range = 3.0
sensing_radius = {sensing}
"""


def _robots(points: np.ndarray) -> str:
    out = []
    for k, (x, y) in enumerate(points):
        out.append(f'[[robots]]\nid = "r{k:02d}"\nposition = [{x:.4f}, {y:.4f}]\n')
    return "\n".join(out)


def _shape(points: np.ndarray) -> str:
    pts = ", ".join(f"[{x:.4f}, {y:.4f}]" for x, y in points)
    return f"[shape]\npoints = [{pts}]\n"


def _obstacle(oid: str, pos, prox: float, **motion) -> str:
    lines = [f'[[obstacles]]\nid = "{oid}"\nposition = [{pos[0]:.4f}, {pos[1]:.4f}]\nproximity = {prox}']
    for k, v in motion.items():
        if isinstance(v, str):
            lines.append(f'{k} = "{v}"')
        elif isinstance(v, bool):
            lines.append(f"{k} = {'true' if v else 'false'}")
        elif isinstance(v, (list, tuple)):
            if v and isinstance(v[0], (list, tuple, np.ndarray)):
                lines.append(f"{k} = [" + ", ".join(f"[{a:.4f}, {b:.4f}]" for a, b in v) + "]")
            else:
                lines.append(f"{k} = [{v[0]:.4f}, {v[1]:.4f}]")
        elif isinstance(v, float) and math.isinf(v):
            lines.append(f"{k} = inf")
        else:
            lines.append(f"{k} = {v}")
    return "\n".join(lines) + "\n"


def _grid(n: int, spacing: float, rng: np.random.Generator, jitter: float = 0.0) -> np.ndarray:
    cols = int(math.ceil(math.sqrt(n)))
    pts = np.array([(k % cols, k // cols) for k in range(n)], float) * spacing
    pts += rng.uniform(-jitter, jitter, pts.shape)
    return pts - pts.mean(axis=0)


def _head(fn: str, args: str, name: str, title: str, *, mode: str, seed: int, goal, epochs: int,
          dt: float = 0.1, speed: float = 1.0, sensing: float = 6.0, shape_gain: float = 1.0,
          orientation: str = '"toward_goal"', network_gain: float = 6.0,
          network_offset: float = 0.8, network_epsilon: float | None = None, n: int = 1) -> str:
    if network_epsilon is None:
        # the gain rule: eps > n sigma(-gain * offset), with a factor of two to spare
        network_epsilon = round(max(0.02, 2.0 * n / (1.0 + math.exp(network_gain * network_offset))), 4)
    return _HEAD.format(title=title, fn=fn, args=args, name=name, dt=dt, epochs=epochs, seed=seed,
                        orientation=orientation, shape_gain=shape_gain, network_gain=network_gain,
                        network_offset=network_offset, network_epsilon=network_epsilon, mode=mode,
                        gx=goal[0], gy=goal[1], speed=speed, sensing=sensing)


def chase(seed: int = 0, n: int = 6, chasers: int = 3, ratio: float = 0.8,
          mode: str = "lockstep", epochs: int = 300, max_accel: float = math.inf) -> str:
    """``n`` robots in a jittered grid drive 20 m to their goal; ``chasers`` obstacles
    chase the nearest robot at ``ratio`` times the robots' speed (1 m/s), starting 5-12 m
    ahead, in the half-plane of the goal (a way out stays behind the team)."""
    rng = np.random.default_rng(seed)
    pts = _grid(n, 1.0, rng, 0.1)
    text = [_head("chase", f"seed={seed}, n={n}, chasers={chasers}, ratio={ratio}, mode={mode!r}",
                  f"chase_{seed}", f"{n} robots, {chasers} chasers at {ratio:g} x robot speed",
                  mode=mode, seed=seed, goal=(20.0, 0.0), epochs=epochs, n=n), _shape(pts), _robots(pts)]
    for k in range(chasers):
        ang = rng.uniform(-0.45 * math.pi, 0.45 * math.pi)
        r = rng.uniform(5.0, 12.0)
        text.append(_obstacle(f"c{k}", (r * math.cos(ang), r * math.sin(ang)), 0.4,
                              motion="adversarial", speed=ratio, max_accel=max_accel))
    return "\n".join(text)


def cross(seed: int = 0, n: int = 8, crossers: int = 4, speed: float = 1.5,
          mode: str = "lockstep", epochs: int = 300) -> str:
    """``n`` robots drive 25 m along +x while ``crossers`` obstacles cross their path along
    +-y at ``speed`` m/s (faster than the robots' 1 m/s for speed > 1), timed to meet the
    team."""
    rng = np.random.default_rng(seed)
    pts = _grid(n, 1.1, rng, 0.1)
    text = [_head("cross", f"seed={seed}, n={n}, crossers={crossers}, speed={speed}, mode={mode!r}",
                  f"cross_{seed}", f"{n} robots, {crossers} obstacles crossing at {speed:g} m/s",
                  mode=mode, seed=seed, goal=(25.0, 0.0), epochs=epochs, n=n,
                  sensing=max(6.0, 2.5 * speed + 3)), _shape(pts), _robots(pts)]
    for k in range(crossers):
        x = rng.uniform(4.0, 20.0)
        up = k % 2 == 0
        lag = rng.uniform(-3.0, 3.0)  # where the team is when the crosser is on its path
        y0 = -(x + lag) * speed if up else (x + lag) * speed
        y0 = float(np.clip(y0, -40.0, 40.0))
        if abs(y0) < 7.0:
            y0 = math.copysign(7.0, y0 if y0 else (-1.0 if up else 1.0))
        text.append(_obstacle(f"x{k}", (x, y0), 0.4, motion="constant",
                              velocity=(0.0, speed if y0 < 0 else -speed)))
    return "\n".join(text)


def head_on(seed: int = 0, per_row: int = 4, gap: float = 2.6, mode: str = "lockstep",
            epochs: int = 250) -> str:
    """Two rows of ``per_row`` robots ``gap`` metres apart swap places: the shape is the
    start with the rows exchanged at a fixed orientation, so every robot meets the other row
    head-on."""
    rng = np.random.default_rng(seed)
    xs = (np.arange(per_row) - (per_row - 1) / 2) * 1.0 + rng.uniform(-0.05, 0.05, per_row)
    a = np.column_stack([xs, np.full(per_row, -gap / 2)])
    b = np.column_stack([xs[::-1] + rng.uniform(-0.05, 0.05, per_row), np.full(per_row, gap / 2)])
    start = np.vstack([a, b])
    swapped = np.vstack([a + [0.0, gap], b - [0.0, gap]])
    text = [_head("head_on", f"seed={seed}, per_row={per_row}, gap={gap}, mode={mode!r}",
                  f"head_on_{seed}", f"two rows of {per_row} robots swap places head-on",
                  mode=mode, seed=seed, goal=tuple(start.mean(axis=0)), epochs=epochs,
                  orientation="0.0", shape_gain=2.0, n=2 * per_row, network_gain=6.0,
                  network_offset=1.0), _shape(swapped), _robots(start)]
    return "\n".join(text)


def irregular(seed: int = 0, n: int = 24, statics: int = 6, crossers: int = 3,
              shape: str = "star", mode: str = "lockstep", epochs: int = 300) -> str:
    """``n`` robots in an irregular ``shape`` ("star": a five-pointed star outline; "random":
    random points at least 0.9 m apart) drive 25 m through ``statics`` static obstacles and
    ``crossers`` crossing ones (0.6-0.9 m/s)."""
    rng = np.random.default_rng(seed)
    if shape == "star":
        ang = np.linspace(0, 2 * math.pi, n, endpoint=False)
        radius = np.where(np.arange(n) % 2 == 0, 4.0, 2.0)
        pts = np.column_stack([radius * np.cos(ang), radius * np.sin(ang)])
    else:
        pts = []
        while len(pts) < n:
            c = rng.uniform(-3.5, 3.5, 2)
            if all(np.linalg.norm(c - p) >= 0.9 for p in pts):
                pts.append(c)
        pts = np.array(pts)
    start = pts + rng.uniform(-0.1, 0.1, pts.shape)
    text = [_head("irregular", f"seed={seed}, n={n}, shape={shape!r}, mode={mode!r}",
                  f"irregular_{seed}", f"{n} robots in a {shape} shape through obstacles",
                  mode=mode, seed=seed, goal=(25.0, 0.0), epochs=epochs, shape_gain=0.5,
                  network_gain=8.0, network_offset=1.0, n=n), _shape(pts), _robots(start)]
    placed: list[np.ndarray] = []
    while len(placed) < statics:
        c = np.array([rng.uniform(8.0, 22.0), rng.uniform(-6.0, 6.0)])
        if all(np.linalg.norm(c - p) >= 3.5 for p in placed):
            placed.append(c)
    for k, c in enumerate(placed):
        text.append(_obstacle(f"s{k}", c, 0.5))
    for k in range(crossers):
        x = rng.uniform(10.0, 20.0)
        v = rng.uniform(0.6, 0.9)
        y0 = -x * v - 2.0 if k % 2 == 0 else x * v + 2.0
        text.append(_obstacle(f"x{k}", (x, y0), 0.4, motion="constant",
                              velocity=(0.0, v if y0 < 0 else -v)))
    return "\n".join(text)


def patrol(seed: int = 0, n: int = 6, patrols: int = 3, speed: float = 0.9,
           max_accel: float = math.inf, mode: str = "lockstep", epochs: int = 300) -> str:
    """``n`` robots drive 20 m while ``patrols`` obstacles patrol looping zig-zag waypoint
    paths across the route at ``speed`` m/s, turning at every waypoint (at once, or within
    ``max_accel``)."""
    rng = np.random.default_rng(seed)
    pts = _grid(n, 1.0, rng, 0.1)
    text = [_head("patrol", f"seed={seed}, n={n}, patrols={patrols}, speed={speed}, mode={mode!r}",
                  f"patrol_{seed}", f"{n} robots past {patrols} obstacles patrolling turning paths",
                  mode=mode, seed=seed, goal=(20.0, 0.0), epochs=epochs, n=n), _shape(pts), _robots(pts)]
    for k in range(patrols):
        x0 = rng.uniform(5.0, 16.0)
        path = [(x0 + rng.uniform(-2, 2), -5.0), (x0 + rng.uniform(-2, 2), 0.0),
                (x0 + rng.uniform(-2, 2), 5.0), (x0 + rng.uniform(-2, 2), 0.0)]
        text.append(_obstacle(f"p{k}", path[-1], 0.4, motion="waypoints", path=path, speed=speed,
                              loop=True, max_accel=max_accel))
    return "\n".join(text)


def lattice(side: int = 8, statics: int = 8, crossers: int = 4, mode: str = "realtime",
            epochs: int = 150, seed: int = 0, chasers: int = 0, chaser_speed: float = 0.8) -> str:
    """A side x side lattice of robots (1.5 m apart) drives 30 m through static obstacles
    and crossers at 0.6 m/s (dt 0.2 s: large teams need more time per epoch). The first
    ``chasers`` crossers chase the nearest robot at ``chaser_speed`` instead (from the same
    start: they stretch the team's network)."""
    rng = np.random.default_rng(seed)
    n = side * side
    pts = np.array([(k % side, k // side) for k in range(n)], float) * 1.5
    pts -= pts.mean(axis=0)
    span = 1.5 * (side - 1)
    args = f"side={side}, mode={mode!r}" + (f", seed={seed}, chasers={chasers}" if chasers else "")
    text = [_head("lattice", args, f"lattice_{n}",
                  f"{n} robots in a lattice through obstacles", mode=mode, seed=seed,
                  goal=(30.0 + span, 0.0), epochs=epochs, dt=0.2, shape_gain=0.3,
                  network_gain=12.0, network_offset=1.2, network_epsilon=0.03, n=n),
            _shape(pts), _robots(pts)]
    placed: list[np.ndarray] = []
    while len(placed) < statics:
        c = np.array([rng.uniform(span / 2 + 6, span / 2 + 26), rng.uniform(-span / 2 - 4, span / 2 + 4)])
        if all(np.linalg.norm(c - p) >= 4.0 for p in placed):
            placed.append(c)
    for k, c in enumerate(placed):
        text.append(_obstacle(f"s{k}", c, 0.4))
    for k in range(crossers):
        x = span / 2 + 8 + 14 * k / max(crossers - 1, 1)
        up = k % 2 == 0
        y = -span / 2 - 8 - 3 * k if up else span / 2 + 8 + 3 * k
        if k < chasers:
            text.append(_obstacle(f"d{k}", (x, y), 0.4, motion="adversarial", speed=chaser_speed))
        else:
            text.append(_obstacle(f"d{k}", (x, y), 0.4, motion="constant", velocity=(0.0, 0.6 if up else -0.6)))
    return "\n".join(text)


def _wall(points: list[tuple[float, float]], prefix: str, prox: float) -> list[str]:
    return [_obstacle(f"{prefix}{k}", p, prox) for k, p in enumerate(points)]


def gap(seed: int = 0, rows: int = 2, cols: int = 3, width: float = 1.0, wall_x: float = 6.0,
        mode: str = "lockstep", epochs: int = 300) -> str:
    """A rows x cols block of robots (1 m apart) drives 14 m along +x through a wall of
    static obstacles (tolerance 0.3 m, centres 0.4 m apart) across x = ``wall_x`` with one
    opening whose clear width between the tolerance discs is ``width`` metres, placed at a
    seeded offset across the route. A robot (tolerance 0.3 m) passes where the clear width
    exceeds 0, two abreast where it exceeds 0.3 m (robot-robot tolerance): single file passes
    any width > 0."""
    rng = np.random.default_rng(seed)
    pts = np.array([(c, r) for r in range(rows) for c in range(cols)], float) * 1.0
    pts -= pts.mean(axis=0)
    pts = pts[:, ::-1] * [1.0, 1.0]  # cols across the route (y), rows along it (x)
    pts = np.column_stack([pts[:, 0], pts[:, 1]])
    start = pts + rng.uniform(-0.05, 0.05, pts.shape)
    prox = 0.3
    centre = rng.uniform(-1.5, 1.5)
    half = width / 2 + prox  # from the opening's centre to the nearest wall centre
    ys = [y for y in np.arange(-8.0, 8.0 + 1e-9, 0.4) if abs(y - centre) >= half]
    lo = [y for y in ys if y < centre]
    hi = [y for y in ys if y > centre]
    wall = [(wall_x, centre - half - 0.4 * k) for k in range(len(lo))][::-1] + \
        [(wall_x, centre + half + 0.4 * k) for k in range(len(hi))]
    n = len(start)
    text = [_head("gap", f"seed={seed}, rows={rows}, cols={cols}, width={width}, mode={mode!r}",
                  f"gap_{seed}", f"a {rows} x {cols} block through a {width:g} m gap in a wall",
                  mode=mode, seed=seed, goal=(14.0, 0.0), epochs=epochs, n=n, orientation='"free"',
                  sensing=6.0), _shape(pts), _robots(start)]
    text += _wall(wall, "w", prox)
    return "\n".join(text)


def cup(seed: int = 0, n: int = 6, depth: float = 3.0, opening: float = 5.0,
        mode: str = "lockstep", epochs: int = 400) -> str:
    """``n`` robots drive 18 m along +x toward a waypoint behind a cup of static obstacles
    (tolerance 0.3 m, centres 0.4 m apart): a U ``opening`` metres wide and ``depth`` deep
    whose mouth faces the team, its bottom across the straight line to the waypoint."""
    rng = np.random.default_rng(seed)
    pts = _grid(n, 1.0, rng, 0.05)
    prox = 0.3
    x0 = 8.0 + rng.uniform(-1.0, 1.0)  # the cup's bottom
    y0 = rng.uniform(-0.5, 0.5)
    half = opening / 2
    wall = [(x0, y) for y in np.arange(y0 - half, y0 + half + 1e-9, 0.4)]
    for side in (-1, 1):
        wall += [(x, y0 + side * half) for x in np.arange(x0 - 0.4, x0 - depth - 1e-9, -0.4)]
    text = [_head("cup", f"seed={seed}, n={n}, depth={depth}, opening={opening}, mode={mode!r}",
                  f"cup_{seed}", f"{n} robots, a cup {opening:g} m wide in front of the waypoint",
                  mode=mode, seed=seed, goal=(18.0, 0.0), epochs=epochs, n=n, orientation='"free"'),
            _shape(pts), _robots(pts)]
    text += _wall(wall, "u", prox)
    return "\n".join(text)


def enclosed(seed: int = 0, n: int = 4, radius: float = 2.5, mode: str = "lockstep",
             epochs: int = 150) -> str:
    """``n`` robots drive toward a waypoint inside a closed ring of static obstacles
    (tolerance 0.3 m, centres 0.4 m apart) of ``radius`` metres: truly blocked, a run that
    must end stalled, never reached."""
    rng = np.random.default_rng(seed)
    pts = _grid(n, 1.0, rng, 0.05)
    goal = (10.0 + rng.uniform(-1, 1), rng.uniform(-1, 1))
    k = int(math.ceil(2 * math.pi * radius / 0.4))
    ring = [(goal[0] + radius * math.cos(a), goal[1] + radius * math.sin(a))
            for a in np.linspace(0, 2 * math.pi, k, endpoint=False)]
    text = [_head("enclosed", f"seed={seed}, n={n}, radius={radius}, mode={mode!r}",
                  f"enclosed_{seed}", f"{n} robots toward a waypoint inside a closed ring",
                  mode=mode, seed=seed, goal=goal, epochs=epochs, n=n, orientation='"free"'),
            _shape(pts), _robots(pts)]
    text += _wall(ring, "o", 0.3)
    return "\n".join(text)


def corridor(seed: int = 0, rows: int = 2, cols: int = 3, width: float = 0.5, length: float = 6.0,
             wall_x: float = 4.0, span: float = 8.0, mode: str = "lockstep", epochs: int = 500) -> str:
    """A rows x cols block of robots (1 m apart) drives along +x toward a waypoint beyond a
    wall across x = ``wall_x`` (``span`` metres each way, from a seeded offset) pierced by
    a corridor ``length`` metres long whose clear width for robot centres is ``width``
    (walls of static obstacles, tolerance 0.3 m, centres 0.4 m apart). Going round the
    wall's end and through the corridor in single file are both ways to the waypoint."""
    rng = np.random.default_rng(seed)
    pts = np.array([(r, c) for r in range(rows) for c in range(cols)], float)
    pts -= pts.mean(axis=0)
    start = pts + rng.uniform(-0.05, 0.05, pts.shape)
    prox = 0.3
    y0 = rng.uniform(-1.0, 1.0)
    half = width / 2 + prox  # from the corridor's centre line to its walls' centres
    wall = []
    for side in (-1, 1):
        wall += [(x, y0 + side * half) for x in np.arange(wall_x, wall_x + length + 1e-9, 0.4)]
        wall += [(wall_x, y0 + side * y) for y in np.arange(half + 0.4, span + 1e-9, 0.4)]
    goal = (wall_x + length + 5.0, y0)
    n = len(start)
    text = [_head("corridor", f"seed={seed}, rows={rows}, cols={cols}, width={width}, length={length}, "
                  f"mode={mode!r}", f"corridor_{seed}",
                  f"a {rows} x {cols} block, a {length:g} m corridor {width:g} m wide through a wall",
                  mode=mode, seed=seed, goal=goal, epochs=epochs, n=n, orientation='"free"'),
            _shape(pts), _robots(start)]
    text += _wall(wall, "w", prox)
    return "\n".join(text)


def ring_swap(seed: int = 0, n: int = 8, radius: float = 3.0, mode: str = "lockstep",
              epochs: int = 300) -> str:
    """``n`` robots on a circle of ``radius`` metres each drive to the point opposite: the
    shape is the start turned by half a turn at a fixed orientation, so every robot's
    straight way crosses every other's at the centre."""
    rng = np.random.default_rng(seed)
    a = np.linspace(0.0, 2 * math.pi, n, endpoint=False) + rng.uniform(-0.05, 0.05)
    start = radius * np.column_stack([np.cos(a), np.sin(a)])
    text = [_head("ring_swap", f"seed={seed}, n={n}, radius={radius}, mode={mode!r}", f"ring_swap_{seed}",
                  f"{n} robots on a circle each drive to the point opposite", mode=mode, seed=seed,
                  goal=(0.0, 0.0), epochs=epochs, orientation="0.0", shape_gain=2.0, n=n,
                  network_gain=6.0, network_offset=1.0), _shape(-start), _robots(start)]
    return "\n".join(text)


_TRACK = """# {title}
# Written by sdpteam.classes.track({args}).
[scenario]
name = "track_{seed}"
dt = 0.2
epochs = {epochs}
seed = {seed}
goal_tolerance = 1.0

[controller]
objective = "max_coverage"
orientation = "free"
shape_gain = 1.0
goal_gain = 2.0
coverage_objective_gain = 0.5
smoothing_gain = 0.05
proximity_gain = 10.0
network_gain = 4.0
network_offset = 1.0
network_epsilon = 0.1
coverage_gain = 40.0
coverage_offset_range = 0.5
coverage_offset_angle = 0.1
coverage_epsilon = 0.15

[world]
mode = "{mode}"
substeps = 5

[agent]
watchdog = 1.0

[shape]
points = [[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]]

[goal]
follow = "t0"

[robot_defaults]
max_speed = 1.0
max_turn_rate = {turn}
proximity = 0.3
comm_range = 6.0
sensing_radius = 8.0
fov = {{ range = 5.0, theta_min = -0.3490658503988659, theta_max = 0.3490658503988659 }}

[[robots]]
id = "r0"
position = [-2.0, -2.0]
heading = 0.7853981633974483
[[robots]]
id = "r1"
position = [2.0, -2.0]
heading = 2.356194490192345
[[robots]]
id = "r2"
position = [2.0, 2.0]
heading = -2.356194490192345
[[robots]]
id = "r3"
position = [-2.0, 2.0]
heading = -0.7853981633974483
"""


def track(seed: int = 0, speed: float = 1.45, legs: int = 3, turn: float = 0.5,
          mode: str = "lockstep", epochs: int = 200) -> str:
    """Four robots with directional sensors (1 m/s, turning at ``turn`` rad/s) cage a
    target that moves at ``speed`` m/s (faster than the robots for speed > 1) along
    ``legs`` straight legs of 4-7 m with seeded turns of 45-120 degrees, then stops."""
    rng = np.random.default_rng(seed)
    pts, heading, p = [], 0.0, np.zeros(2)
    for _ in range(legs):
        heading += rng.choice([-1, 1]) * rng.uniform(math.pi / 4, 2 * math.pi / 3)
        p = p + rng.uniform(4.0, 7.0) * np.array([math.cos(heading), math.sin(heading)])
        pts.append(p.copy())
    args = f"seed={seed}, speed={speed}, legs={legs}, turn={turn}, mode={mode!r}"
    text = [_TRACK.format(title=f"caging a target at {speed:g} m/s that turns, then stops",
                          args=args, seed=seed, epochs=epochs, mode=mode, turn=turn)]
    text.append(f'[[targets]]\nid = "t0"\nposition = [0.0, 0.0]\nmotion = "waypoints"\n'
                f"path = [{', '.join(f'[{a:.3f}, {b:.3f}]' for a, b in pts)}]\nspeed = {speed}\n")
    return "\n".join(text)


_FLIGHT = """# {title}
# Written by sdpteam.classes.flight({args}).
[scenario]
name = "flight_{seed}"
dt = 0.1
epochs = {epochs}
seed = {seed}
goal_tolerance = 1.0

[controller]
objective = "none"
orientation = "toward_goal"
shape_gain = 1.0
goal_gain = 2.0
smoothing_gain = 0.01
proximity_gain = 10.0
network_gain = 6.0
network_offset = 0.8
network_epsilon = {network_epsilon}

[world]
mode = "{mode}"
substeps = 4
floor = 0.0

[agent]
watchdog = 1.0

[goal]
waypoint = [{goal}]

[robot_defaults]
max_speed = 1.0
proximity = 0.3
comm_range = 3.0
sensing_radius = 6.0
"""


def _xyz(p) -> str:
    return ", ".join(f"{v:.4f}" for v in p)


def flight(seed: int = 0, n: int = 8, statics: int = 4, movers: int = 3, speed: float = 0.9,
           mode: str = "lockstep", epochs: int = 300) -> str:
    """A 3-D team: ``n`` robots in two layers (three from 9 robots) 1.2 m apart fly 14-18 m
    to a waypoint up to 3 m higher or 0.5 m lower, above a floor at z = 0, in their shape
    turned toward the goal. ``statics`` static obstacles stand near the route at random
    heights; ``movers`` obstacles move in random 3-D directions at ``speed`` m/s, timed to
    meet the team on its way (every third a patrol that turns back and forth across the
    route instead of a constant velocity)."""
    rng = np.random.default_rng(seed)
    layers = 2 if n <= 8 else 3
    per = int(math.ceil(n / layers))
    pts = np.vstack([np.column_stack([_grid(per, 1.1, rng, 0.05), np.full(per, 1.2 * k)])
                     for k in range(layers)])[:n]
    pts -= pts.mean(axis=0)
    start = pts + [0.0, 0.0, 1.2 * (layers - 1) / 2 + 1.0] + rng.uniform(-0.05, 0.05, pts.shape)
    ang = rng.uniform(-math.pi, math.pi)
    dist = rng.uniform(14.0, 18.0)
    centre = start.mean(axis=0)
    goal = centre + [dist * math.cos(ang), dist * math.sin(ang), rng.uniform(-0.5, 3.0)]
    args = f"seed={seed}, n={n}, statics={statics}, movers={movers}, speed={speed}, mode={mode!r}"
    eps = round(max(0.02, 2.0 * n / (1.0 + math.exp(6.0 * 0.8))), 4)
    text = [_FLIGHT.format(title=f"{n} robots in 3-D, {statics} static obstacles and {movers} "
                                 f"movers at {speed:g} m/s", args=args, seed=seed, epochs=epochs,
                           network_epsilon=eps, mode=mode, goal=_xyz(goal))]
    text.append("[shape]\npoints = [" + ", ".join(f"[{_xyz(p)}]" for p in pts) + "]\n")
    text += [f'[[robots]]\nid = "r{k:02d}"\nposition = [{_xyz(p)}]\n' for k, p in enumerate(start)]
    route = goal - centre
    side = np.array([-route[1], route[0], 0.0]) / np.linalg.norm(route[:2])
    placed: list[np.ndarray] = []
    for k in range(statics):
        for _ in range(100):  # clear of the start, the goal and each other
            c = centre + rng.uniform(0.25, 0.8) * route + rng.uniform(-1.5, 1.5) * side
            c[2] = max(0.8, c[2] + rng.uniform(-1.5, 1.5))
            if (np.linalg.norm(start - c, axis=1).min() > 2.5 and np.linalg.norm(goal - c) > 2.5
                    and all(np.linalg.norm(c - q) > 1.5 for q in placed)):
                placed.append(c)
                text.append(f'[[obstacles]]\nid = "s{k}"\nposition = [{_xyz(c)}]\nproximity = 0.5\n')
                break
    for k in range(movers):
        for _ in range(100):  # a start clear of the robots' (2.5 m)
            f = rng.uniform(0.3, 0.8)
            meet = centre + f * route + [0.0, 0.0, rng.uniform(-0.5, 0.5)]
            d = rng.normal(size=3)
            d[2] *= 0.5
            d /= np.linalg.norm(d)
            t = f * dist + rng.uniform(-2.0, 2.0)  # when the team passes there, at about 1 m/s
            p0 = meet - d * speed * max(t, 4.0)
            if p0[2] < 0.5:  # from above rather than out of the ground
                d[2] = -d[2]
                p0 = meet - d * speed * max(t, 4.0)
            ends = [meet + 4.0 * d, meet - 4.0 * d]
            for e in ends:
                e[2] = max(e[2], 0.5)
            first = ends[1] if k % 3 == 2 else p0
            if np.linalg.norm(start - first, axis=1).min() > 2.5:
                break
        if k % 3 == 2:
            text.append(f'[[obstacles]]\nid = "m{k}"\nposition = [{_xyz(ends[1])}]\nproximity = 0.4\n'
                        f'motion = "waypoints"\npath = [' + ", ".join(f"[{_xyz(e)}]" for e in ends)
                        + f"]\nspeed = {speed}\nloop = true\n")
        else:
            text.append(f'[[obstacles]]\nid = "m{k}"\nposition = [{_xyz(p0)}]\nproximity = 0.4\n'
                        f'motion = "constant"\nvelocity = [{_xyz(d * speed)}]\n')
    return "\n".join(text)


def seed_range(text: str) -> list[int]:
    """Seeds written as a command line gives them: "0-29", "3", "0-2,7,10-12"."""
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        try:
            lo, hi = int(a), int(b or a)
        except ValueError:
            raise ValueError(f"seeds: {part!r} is not a seed or a range like 0-29") from None
        out.extend(range(lo, hi + 1))
    return out


CLASSES = {"chase": chase, "cross": cross, "head_on": head_on, "irregular": irregular,
           "patrol": patrol, "lattice": lattice, "gap": gap, "cup": cup,
           "enclosed": enclosed, "corridor": corridor, "ring_swap": ring_swap, "track": track,
           "flight": flight}
