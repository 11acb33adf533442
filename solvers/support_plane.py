"""The support-plane problems of paper ``000`` (eqs. 4-11) in the camera frame.

Points are ``(n, 3) float64`` in the camera frame (x right, y down, z forward, metres). The floor is
below the camera, at large ``y``, and every point lies on or above it. Eq. 5 writes the plane as
``y = t1 x + t2 z + t3``; a point's vertical gap above the plane is ``t1 x + t2 z + t3 - y >= 0``
(eq. 9 with the y axis flipped), and eq. 10 minimises the summed gaps.

Planes leave this module as ``(a, b, c, d)`` with a unit normal pointing from the floor towards the
camera: ``a x + b y + c z + d`` is the height above the floor and ``d`` the camera's height.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from . import highs as _highs

SolverName = Literal["highs"]
SOLVERS: tuple[str, ...] = ("highs",)


@dataclass(frozen=True)
class PlaneFit:
    """A fitted support plane.

    Attributes
    ----------
    plane : (4,) float64
        ``(a, b, c, d)``, unit normal towards the camera (NaN when no plane was found).
    slopes : (3,) float64
        ``(t1, t2, t3)`` of eq. 11, ``y = t1 x + t2 z + t3``.
    objective : float
        The LP objective: the summed vertical gaps of eq. 7 (metres).
    status : str
        One of :data:`solvers.result.STATUSES`.
    message : str
    nit : int
    time_ms : float
    solver : str
    n_points : int
    gap : float
        Certified duality gap where the backend gives one.
    """

    plane: np.ndarray
    slopes: np.ndarray
    objective: float
    status: str
    message: str
    nit: int
    time_ms: float
    solver: str
    n_points: int
    gap: float = float("nan")

    @property
    def success(self) -> bool:
        return self.status == "optimal"


def check_points(points: object, *, min_points: int = 3) -> np.ndarray:
    """Convert to ``(n, 3) float64`` and check; raise ``ValueError`` on bad input."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"points must be (n, 3), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("points must be finite (drop NaN/inf rows first)")
    if arr.shape[0] < min_points:
        raise ValueError(f"points must hold at least {min_points} rows, got {arr.shape[0]}")
    return np.ascontiguousarray(arr)


def plane_from_slopes(slopes: object) -> np.ndarray:
    """``(t1, t2, t3)`` of ``y = t1 x + t2 z + t3`` to ``(a, b, c, d)`` with a unit normal upwards.

    The height above the plane is ``(t1 x + t2 z + t3 - y) / sqrt(1 + t1^2 + t2^2)``, so the
    normal is ``(t1, -1, t2)`` normalised and ``d = t3 / norm`` (the perpendicular form of eq. 16).
    """
    t1, t2, t3 = np.asarray(slopes, dtype=np.float64)
    norm = float(np.sqrt(1.0 + t1 * t1 + t2 * t2))
    return np.array([t1, -1.0, t2, t3]) / norm


def slopes_from_plane(plane: object) -> np.ndarray:
    """Inverse of :func:`plane_from_slopes`; the plane must not be vertical (``b != 0``)."""
    a, b, c, d = np.asarray(plane, dtype=np.float64)
    if abs(b) < 1e-12:
        raise ValueError("plane must not be vertical (b == 0)")
    return np.array([a, c, d]) / -b


def vertical_gaps(points: np.ndarray, slopes: np.ndarray) -> np.ndarray:
    """``(n,)``: each point's vertical gap above the plane, eq. 9 (negative below it)."""
    t1, t2, t3 = slopes
    return t1 * points[:, 0] + t2 * points[:, 2] + t3 - points[:, 1]


def hard_support_plane(points: object, *, solver: SolverName = "highs",
                       tol: float = 1e-9) -> PlaneFit:
    """Eq. 10: the plane below every point with the least summed vertical gap.

    Parameters
    ----------
    points : (n, 3) array_like
        Camera-frame points, at least 3.
    solver : {"highs"}
        Backend; ``"highs"`` solves the exact LP optimum with HiGHS by row generation (a small
        model of the most violated points, grown until no point is below the plane by more than
        ``tol``), so a full 640x480 cloud never becomes a 300k-row model.
    tol : float
        Feasibility tolerance in metres.

    Returns
    -------
    PlaneFit
        The exact LP optimum when ``status == "optimal"``.
    """
    pts = check_points(points)
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    start = time.perf_counter()
    centroid = pts.mean(axis=0)
    # Centring x and z makes t3 the plane's y over the centroid: eq. 8 then reads
    # "minimise m * t3" and the LP is well scaled whatever the cloud's offset.
    xz = pts[:, [0, 2]] - centroid[[0, 2]]
    res = _highs.lowest_plane_over_centroid(xz, pts[:, 1], tol=tol)
    t1, t2, t3c = res.x
    slopes = np.array([t1, t2, t3c - t1 * centroid[0] - t2 * centroid[2]])
    elapsed = (time.perf_counter() - start) * 1e3
    if res.status != "optimal":
        nan4 = np.full(4, np.nan)
        return PlaneFit(nan4, np.full(3, np.nan), float("nan"), res.status, res.message, res.nit,
                        elapsed, solver, pts.shape[0])
    objective = float(np.sum(vertical_gaps(pts, slopes)))
    return PlaneFit(plane_from_slopes(slopes), slopes, objective, "optimal", res.message, res.nit,
                    elapsed, solver, pts.shape[0], res.gap)
