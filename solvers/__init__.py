"""Numerical core of floorlp: plain numpy in, frozen results out; no Open3D, no files, no GUI."""

from __future__ import annotations

from typing import Literal

from .highs import solve_structured
from .result import STATUSES, LPResult, Status, StructuredLP, check_result
from .structured import solve_barrier
from .support_plane import PlaneFit, hard_support_plane, plane_from_slopes

__all__ = [
    "STATUSES",
    "LPResult",
    "PlaneFit",
    "Status",
    "StructuredLP",
    "check_result",
    "hard_support_plane",
    "plane_from_slopes",
    "solve",
    "solve_barrier",
    "solve_structured",
]


def solve(problem: StructuredLP, *, solver: Literal["barrier", "highs"] = "barrier",
          **options: object) -> LPResult:
    """Solve a :class:`StructuredLP` with the named backend (both return after ``check_result``).

    Parameters
    ----------
    problem : StructuredLP
    solver : {"barrier", "highs"}
        :func:`solvers.structured.solve_barrier` (paper ``001``'s Schur-complement barrier
        method) or :func:`solvers.highs.solve_structured` (HiGHS, the reference).
    **options
        Passed to the backend (e.g. ``tol`` for barrier, ``method`` for highs).
    """
    if solver == "barrier":
        return solve_barrier(problem, **options)  # type: ignore[arg-type]
    if solver == "highs":
        return solve_structured(problem, **options)  # type: ignore[arg-type]
    raise ValueError(f"solver must be 'barrier' or 'highs', got {solver!r}")
