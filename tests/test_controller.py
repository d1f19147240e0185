"""The certified step: programs, fallbacks, degenerate and bad input."""

import numpy as np
import pytest

from coordinator import (
    Controller, ControllerParams, FieldOfView, Goal, Obstacles, RobotSpec, Targets, TeamState,
)
from coordinator.formulations import CvxpyDense
from coordinator.program import Solution
from sdpteam.errors import InvalidInput

from .conftest import pair_distances

PARAMS = ControllerParams(network_offset=0.8)


def team(n, speed=1.0, **kw):
    return [RobotSpec(f"r{i}", max_speed=speed, proximity=0.3, comm_range=3.0, **kw) for i in range(n)]


def line(n, spacing=1.0):
    return TeamState(np.column_stack([np.arange(n) * spacing, np.zeros(n)]))


def test_nan_is_refused_with_the_entry_named():
    with pytest.raises(InvalidInput, match=r"state.positions: entry \(1, 0\) is nan"):
        TeamState([[0, 0], [np.nan, 1]])
    with pytest.raises(InvalidInput, match="obstacles.velocities"):
        Obstacles(("o",), [[0, 0]], [[np.inf, 0]], [0.3])


def test_wrong_team_size_is_refused():
    ctrl = Controller(team(3), None, PARAMS, 0.1)
    with pytest.raises(InvalidInput, match="state has 2 robots, the team has 3"):
        ctrl.step(line(2))


def test_bad_parameters_are_refused_by_name():
    with pytest.raises(InvalidInput, match="max_speed"):
        RobotSpec("r0", max_speed=-1, proximity=0.3, comm_range=3)
    with pytest.raises(InvalidInput, match="A3"):
        RobotSpec("r0", max_speed=1, proximity=3, comm_range=3)
    with pytest.raises(InvalidInput, match="controller.objective"):
        ControllerParams(objective="fastest")
    with pytest.raises(InvalidInput, match="dt"):
        Controller(team(2), None, PARAMS, 0.0)
    with pytest.raises(InvalidInput, match="appears twice"):
        Controller([RobotSpec("a", 1, 0.3, 3), RobotSpec("a", 1, 0.3, 3)], None, PARAMS, 0.1)


def test_programs_are_labelled():
    st = line(3)
    obs = Obstacles(("o",), [[1.0, 3.0]], None, [0.3])
    assert Controller(team(3), None, PARAMS, 0.1).step(st).program == "thm4.2"
    assert Controller(team(3), None, PARAMS, 0.1).step(st, obs).program == "thm5.1"
    assert Controller(team(3), None, PARAMS, 0.1, goal=Goal([5, 5])).step(st, obs).program == "cor6.1"
    fov = FieldOfView(5.0, -0.5, 0.5)
    params = ControllerParams(network_offset=0.8, coverage_gain=40, coverage_offset_angle=0.1,
                              coverage_epsilon=0.2)
    r = Controller(team(3, fov=fov, max_turn_rate=0.1), None, params, 0.1).step(
        TeamState(st.positions, [0.0, 0.0, 0.0]), obs, Targets(("t",), [[4.0, 0.0]]))
    assert r.program == "cor6.2" and r.certified
    assert np.all(np.abs(r.turn_rates) <= 0.1 + 1e-7)


def test_single_robot_drives_to_its_goal():
    ctrl = Controller(team(1), None, PARAMS, 0.1, goal=Goal([1.0, 0.0]))
    st = TeamState([[0.0, 0.0]])
    for _ in range(12):
        r = ctrl.step(st)
        assert r.certified
        st = TeamState(r.positions)
    assert np.linalg.norm(st.positions[0] - [1, 0]) < 1e-4


def test_speed_limits_hold_and_certified_steps_pass_every_certificate():
    rng = np.random.default_rng(5)
    shape = np.array([[0, 0], [1, 0], [0.5, 0.8], [1.5, 0.8]])
    for trial in range(6):
        pos = np.array([[0, 0], [1.1, 0], [0.3, 1.0], [1.6, 1.2]]) + rng.normal(0, 0.05, (4, 2))
        ctrl = Controller(team(4, speed=rng.uniform(0.2, 1.5)), shape, PARAMS, 0.1,
                          goal=Goal(rng.uniform(-5, 5, 2)))
        obs = Obstacles(("o",), [rng.uniform(2, 4, 2)], [rng.uniform(-1, 1, 2)], [0.4])
        r = ctrl.step(TeamState(pos), obs)
        assert r.certified
        assert all(c.passed for c in r.certificates.values())
        speeds = np.linalg.norm(r.velocities, axis=1)
        assert (speeds <= ctrl.team.max_speed * (1 + 1e-6)).all()


@pytest.mark.parametrize("where", ["robots", "obstacle"])
def test_coincident_bodies_are_a_recovery_that_moves_them_apart(where):
    """A state already inside a tolerance is refused by validation, and the controller does
    not hold for ever: it reports 'recovering' with the pair and steers the margin up."""
    ctrl = Controller(team(3), None, PARAMS, 0.1)
    if where == "robots":
        st, obs, pair = TeamState([[0, 0], [0, 0], [1, 0]]), None, "r0-r1"
        others = lambda q: np.linalg.norm(q[0] - q[1])
    else:
        st, obs, pair = line(3), Obstacles(("rock",), [[1.0, 0.0]], None, [0.3]), "r1-rock"
        others = lambda q: np.linalg.norm(q[1] - [1.0, 0.0])
    rep = ctrl.validate(st, obs)
    assert any(v.subject == pair for v in rep.violations), rep.violations
    r = ctrl.step(st, obs)
    assert r.status == "recovering" and not r.certified
    assert pair in r.message and r.inside and r.inside[0][0] == pair and r.inside[0][1] < 0
    assert others(r.positions) > others(st.positions) + 0.05  # moved apart, not held
    assert (np.linalg.norm(r.velocities, axis=1) <= 1.0 + 1e-9).all()


def test_unescapable_obstacle_is_reported_and_the_safest_step_taken():
    # a fast obstacle will be on top of a slow robot next epoch whatever it does
    ctrl = Controller(team(2, speed=0.1), None, PARAMS, 0.1)
    obs = Obstacles(("bullet",), [[-0.6, 0.0]], [[6.0, 0.0]], [0.3])
    r = ctrl.step(line(2), obs)
    assert not r.certified and r.status in ("uncertified_step", "uncertified_hold")
    assert "clearance" in r.failed and "clearance" in r.message
    hold = next(a for a in r.attempts if a.kind == "hold")
    assert r.certificates["clearance"].value >= hold.clearance  # nothing safer was available
    tried = [a.clearance for a in r.attempts if a.clearance is not None]
    assert r.certificates["clearance"].value == pytest.approx(max(tried))


class FirstStepCollides:
    """A formulation whose first answer drives r0 into r1: the ladder must reject it."""

    def __init__(self, x0=0.1):
        self.calls = 0
        self.x0 = x0
        self.inner = CvxpyDense()

    def __call__(self, prog):
        self.calls += 1
        if self.calls == 1:
            x = np.zeros(prog.nvar)
            x[0] = self.x0  # r0 from (0,0) toward r1 at (0.38, 0)
            return Solution("optimal", x, iterations=1)
        return self.inner(prog)


def test_an_uncertified_solution_is_never_returned():
    form = FirstStepCollides()
    ctrl = Controller(team(2), None, PARAMS, 0.1, goal=Goal([3, 0]), formulation=form)
    r = ctrl.step(line(2, spacing=0.38))
    assert r.status == "reduced_step" and r.certified
    assert "proximity" in r.attempts[0].failed and "clearance" in r.attempts[0].failed
    assert pair_distances(r.positions, r.positions)[0, 1] >= 0.3


def test_a_solution_beyond_the_speed_limit_is_refused_not_clipped():
    """Clipping a bogus 0.95 m step to the 0.1 m limit would pass the checks; the answer is
    refused instead (only solver-tolerance excesses are clipped)."""
    ctrl = Controller(team(2), None, PARAMS, 0.1, goal=Goal([3, 0]), formulation=FirstStepCollides(0.95))
    r = ctrl.step(line(2))
    assert r.attempts[0].failed[:1] == ("speed_limit",)
    assert r.status == "reduced_step" and r.certified


def test_solver_error_falls_back_to_a_certified_hold():
    ctrl = Controller(team(2), None, PARAMS, 0.1, goal=Goal([3, 0]),
                      formulation=lambda prog: Solution("error", None, message="boom"))
    r = ctrl.step(line(2))
    assert r.status == "fallback_hold" and r.certified
    kinds = [a.kind for a in r.attempts]
    assert kinds == ["nominal"] * (len(PARAMS.step_scales) + 1) + [
        "escape:all", "escape:proximity", "escape:clearance", "hold"]
    assert all(a.solver_status == "error" for a in r.attempts[:-1])
    np.testing.assert_array_equal(r.velocities, 0.0)


def test_custom_convex_objective():
    import cvxpy as cp

    params = ControllerParams(network_offset=0.8, shape_gain=0.0,
                              objective=lambda v: cp.sum(v.positions[:, 1]))  # drive down
    r = Controller(team(3), None, params, 0.1).step(line(3))
    assert r.certified and (r.velocities[:, 1] < -0.99).all()
    assert "gamma" in r.terms


def test_result_record_is_json_ready():
    import json

    r = Controller(team(3), None, PARAMS, 0.1, goal=Goal([3, 3])).step(line(3))
    d = r.to_dict()
    json.dumps(d, allow_nan=False)
    assert set(d["lambda2"]) == {"proximity", "network", "coverage"}
    assert d["lambda2"]["coverage"] is None and d["lambda2"]["network"] > 0.1
    assert d["certificates"]["network"]["passed"] is True
    assert d["solver_status"] == "optimal" and d["iterations"] > 0
