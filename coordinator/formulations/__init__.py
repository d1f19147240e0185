"""Ways to solve an :class:`~coordinator.program.EpochProgram`.

Every formulation is a callable ``solve(program) -> Solution``. ``cvxpy_dense`` is the
readable reference: the paper's dense J-projected LMIs written in cvxpy, solved by Clarabel.
"""

from .clarabel_direct import ClarabelDense, ClarabelSparse


def _cvxpy_dense(*args, **options):
    """CvxpyDense(*args, **options), importing cvxpy (about a second) only when the
    reference is used."""
    from .cvxpy_dense import CvxpyDense
    return CvxpyDense(*args, **options)


_cvxpy_dense.name = "cvxpy_dense"


FORMULATIONS = {"cvxpy_dense": _cvxpy_dense, "clarabel_dense": ClarabelDense,
                "clarabel_sparse": ClarabelSparse}


def __getattr__(name: str):
    if name == "CvxpyDense":
        from .cvxpy_dense import CvxpyDense
        return CvxpyDense
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = ["ClarabelDense", "ClarabelSparse", "CvxpyDense", "FORMULATIONS", "default_formulation"]


def default_formulation(n_nodes: int, objective) -> str:
    """The formulation the coordinator uses: the sparse direct one at every team size
    (it reaches the paper form's optimum, or a point within its ``inner_gap`` of it that
    satisfies every LMI, see tests/test_formulations.py, and is the fastest measured at
    every size), except for a user-supplied cvxpy objective, which
    only the cvxpy reference can take. ``n_nodes``: robots + obstacles."""
    return "cvxpy_dense" if callable(objective) else "clarabel_sparse"
