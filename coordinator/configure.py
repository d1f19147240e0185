"""The coordinator's side of a scenario: its controller, initial state and checks.

A :class:`sdpteam.scenario.Scenario` is the shared layer's description of a run, read
by every role; it knows nothing of the controller. This module builds the coordinator's
objects from it::

    from sdpteam.scenario import load
    from sdpteam.coordinator import make_controller, initial_state, validate

    sc = load("paper_formation")
    report = validate(sc)               # every certificate at the start, the gain rules
    ctrl = make_controller(sc)          # the per-epoch program
    result = ctrl.step(initial_state(sc))
"""

from __future__ import annotations

import numpy as np

from sdpteam.errors import InvalidInput

from .certificates import ValidationReport, Violation
from .controller import Controller
from .model import FieldOfView, Goal, Obstacles, RobotSpec, Targets, TeamState


def arc_allowance(robot) -> float:
    """How far a robot's axle centre can be from the point the controller moves (m): its
    axle_offset for a unicycle, 0 for a holonomic robot. A unicycle's drive moves that point
    at the commanded velocity exactly (world.sim.World.wheels, docs/robot-kinematics.md),
    and its axle centre is always axle_offset behind it, wherever its heading turns."""
    return robot.axle_offset if robot.unicycle else 0.0


def body_allowance(scenario) -> float:
    """E: the largest arc_allowance of the team's robots (0 for a holonomic team). The
    controller keeps every pair of controlled points 2 E farther apart than their tolerance,
    every obstacle E farther, and every radio link 2 E shorter than its range, so that the
    certificates hold for the axle centres (docs/robot-kinematics.md)."""
    return max((arc_allowance(r) for r in scenario.robots), default=0.0)


def control_points(scenario, ids, poses) -> np.ndarray:
    """The controlled points (n, dim) of the robots ``ids`` at ``poses`` (n, dim + 1: the
    position, for a unicycle its axle's centre, and the heading): the position itself for a
    holonomic robot, axle_offset ahead of the axle for a unicycle (planar teams only)."""
    D = scenario.dim
    poses = np.asarray(poses, float).reshape(-1, D + 1)
    ahead = np.array([scenario.robot(r).axle_offset for r in ids], float)
    if not ahead.any():
        return poses[:, :D].copy()
    return poses[:, :D] + ahead[:, None] * np.column_stack([np.cos(poses[:, D]), np.sin(poses[:, D])])


def robot_specs(scenario, robot_ids=None) -> tuple[RobotSpec, ...]:
    """The RobotSpecs of the team, or of the robots ``robot_ids`` (in scenario order): for a
    team with unicycles, of the controlled points (body_allowance)."""
    keep = set(scenario.subset(robot_ids))
    grow = body_allowance(scenario)
    return tuple(
        RobotSpec(id=r.id, max_speed=r.point_speed, proximity=r.proximity + 2 * grow,
                  comm_range=r.comm_range - 2 * grow, max_turn_rate=r.max_turn_rate,
                  fov=FieldOfView(r.fov.range, r.fov.theta_min, r.fov.theta_max, r.fov.phi_min,
                                  r.fov.phi_max) if r.fov else None)
        for k, r in enumerate(scenario.robots) if k in keep
    )


def make_controller(scenario, formulation=None, robot_ids=None) -> Controller:
    """The Controller for ``scenario``, or for the robots ``robot_ids`` only (the rest of
    the team lost): their rows of the shape and goal weights."""
    keep = scenario.subset(robot_ids)
    if not keep:
        raise InvalidInput("make_controller: no robots left to control")
    goal = None
    if scenario.goal is not None:
        wp = scenario.goal.waypoint
        if wp is None:  # follow a target: the waypoint is updated every epoch
            wp = (np.array(next(t for t in scenario.targets if t.id == scenario.goal.follow).position)
                  + scenario.follow_offset)
        w = None if scenario.goal.weights is None else np.array(scenario.goal.weights, float)[keep]
        if w is not None and not w.sum() > 0:
            w = None  # the leader's weight was all on lost robots: the centroid leads
        goal = Goal(np.array(wp), w)
    shape = None if scenario.shape is None else np.array(scenario.shape, float)[keep]
    return Controller(robot_specs(scenario, robot_ids), shape, scenario.controller_params(),
                      scenario.dt, goal=goal, formulation=formulation, latency=scenario.latency,
                      late_windows=scenario.late_windows, dim=scenario.dim, floor=scenario.world.floor)


def initial_state(scenario) -> TeamState:
    """The team's controlled points and (with directional sensors) headings at the start."""
    pos = control_points(scenario, scenario.robot_ids,
                         [(*r.position, r.heading) for r in scenario.robots])
    head = (np.array([r.heading for r in scenario.robots], float)
            if scenario.directional else None)
    return TeamState(pos, head)


def observed_obstacles(scenario) -> Obstacles:
    """The obstacles as the controller would see them at the start: positions, no velocity,
    proximity and the declared bounds (and, with unicycles, the body allowance as radius)."""
    obs = scenario.obstacles
    return Obstacles(tuple(o.id for o in obs),
                     np.array([o.position for o in obs], float).reshape(-1, scenario.dim), None,
                     [o.proximity for o in obs], [o.max_speed for o in obs],
                     [o.max_accel for o in obs], radius=np.full(len(obs), body_allowance(scenario)))


def validate(scenario) -> ValidationReport:
    """Build the controller and check the initial state against every certificate, the
    gain rules and the sensing horizon.

    Returns the controller's ValidationReport (obstacles and targets at their initial
    positions) with the sensing-horizon violations added."""
    ctrl = make_controller(scenario)
    tg = Targets(tuple(t.id for t in scenario.targets),
                 np.array([t.position for t in scenario.targets], float).reshape(-1, scenario.dim))
    report = ctrl.validate(initial_state(scenario), observed_obstacles(scenario), tg)
    violations = report.violations
    grow = body_allowance(scenario)
    if grow > 0:  # say why a unicycle team's ranges and tolerances are not the declared ones
        note = (f" (with unicycles the controller plans the points axle_offset ahead of the axles: "
                f"tolerances {2 * grow:g} m larger, obstacles {grow:g} m farther and radio ranges "
                f"{2 * grow:g} m shorter than declared; a smaller axle_offset leaves more, "
                "docs/robot-kinematics.md)")
        violations = tuple(Violation(v.kind, v.subject, v.message + note)
                           if v.kind in ("network", "proximity") else v for v in violations)
    return ValidationReport(violations + tuple(sensing_violations(scenario)), report.certificates)


def sensing_violations(scenario) -> list[Violation]:
    """The sensing-horizon rule (DESIGN.md section 3): an obstacle first seen at the
    edge of a robot's sensing radius R must not be able to reach its tolerance before
    the next observation's command takes over, i.e. within dt + latency, nor while the
    robot may then run a contingency for late_windows windows (K), in which it may go on
    moving (a continuation):

        R >= max(p_robot, p_obstacle) + (v_robot + V_obstacle) (dt + latency + K dt).

    With unicycles the controller keeps its points max(p_robot + 2E, p_obstacle) + E from an
    obstacle and moves them at point_speed, and a robot's sensors sit at its axle, l behind
    its point (body_allowance, arc_allowance), so there

        R >= max(p_robot + 2E, p_obstacle) + E + l + (point_speed + V) (dt + latency + K dt).

    One violation per obstacle class (proximity, max_speed), naming the robots, the
    obstacles and the fix."""
    held = scenario.dt + scenario.latency + scenario.late_windows * scenario.dt
    grow = body_allowance(scenario)
    classes: dict[tuple[float, float], list[str]] = {}
    for o in scenario.obstacles:
        classes.setdefault((o.proximity, o.max_speed), []).append(o.id)
    out = []
    for (p_o, v_o), oids in sorted(classes.items()):
        short = []
        need_max = 0.0
        for r in scenario.robots:
            need = (max(r.proximity + 2 * grow, p_o) + grow + arc_allowance(r)
                    + (r.point_speed + v_o) * held)
            if r.sensing_radius < need - 1e-12:
                short.append(r.id)
                need_max = max(need_max, need)
        if short:
            names = ", ".join(short[:6]) + (f" and {len(short) - 6} more" if len(short) > 6 else "")
            obs = ", ".join(oids[:6]) + (f" and {len(oids) - 6} more" if len(oids) > 6 else "")
            out.append(Violation(
                "sensing_horizon", f"{short[0]}/{oids[0]}",
                f"robots {names}: sensing_radius below max(p) + (v_robot + V) (dt + latency + "
                f"late_windows dt){' (with the unicycles offsets)' if grow > 0 else ''} = "
                f"{need_max:.3f} m for obstacles {obs} (proximity "
                f"{p_o:g} m, max_speed {v_o:g} m/s, dt {scenario.dt:g} s, latency {scenario.latency:g} s, "
                f"late_windows {scenario.late_windows}): such an obstacle first sensed at the edge "
                f"could reach the tolerance within one epoch and the contingency it covers. Raise "
                f"sensing_radius to at least {need_max:.3f} m, or lower the obstacles' "
                "max_speed, dt, the latency or [world] late_windows"))
    return out
