"""Ways to solve an :class:`~coordinator.program.EpochProgram`.

Every formulation is a callable ``solve(program) -> Solution``. ``cvxpy_dense`` is the
readable reference: the paper's dense J-projected LMIs written in cvxpy, solved by Clarabel.
"""

from .cvxpy_dense import CvxpyDense

FORMULATIONS = {"cvxpy_dense": CvxpyDense}

__all__ = ["CvxpyDense", "FORMULATIONS"]
