"""Paper Algorithms 1 and 2 on hand-checked small examples."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from solvers.stabilization import normal_angle, offset_plane, stabilized_support_plane
from solvers.support_plane import hard_support_plane, plane_from_slopes

FLOOR = np.array([0.0, -1.0, 0.0, 1.0])  # y = 1: a floor 1 m below the camera


def grid(n: int = 5) -> np.ndarray:
    x, z = np.meshgrid(np.linspace(-1.0, 1.0, n), np.linspace(1.0, 3.0, n))
    return np.column_stack([x.ravel(), np.ones(n * n), z.ravel()])


def test_clean_floor_is_stable_after_two_fits() -> None:
    # Fit 1 is the floor; all 25 points are plane points (r = 1); ceil(0.2 * 25) = 5 are omitted;
    # fit 2 is the same plane (theta = 0 < th1, r = 20/20 > th2): stop.
    fit = stabilized_support_plane(grid(), lam=0.2, th1=0.01, th2=0.01, band=0.05, solver="exact")
    assert fit.status == "optimal" and fit.converged
    assert fit.nit == 2
    assert math.isinf(fit.thetas[0]) and fit.thetas[1] == pytest.approx(0.0, abs=1e-9)
    assert np.allclose(fit.ratios, [1.0, 1.0])
    assert int(fit.kept.sum()) == 20
    assert np.allclose(fit.plane, FLOOR, atol=1e-9)


def test_first_type_noise_point_is_omitted() -> None:
    # One point 30 cm below the floor: eq. 10 rests on it and tilts; Algorithm 1 omits the
    # lowest plane points first, so the outlier goes in round 1 and the floor comes back.
    pts = np.vstack([grid(), [[0.5, 1.3, 2.5]]])
    lp = hard_support_plane(pts, solver="exact")
    assert lp.success
    assert abs(pts[-1] @ lp.plane[:3] + lp.plane[3]) < 1e-9  # the LP plane touches the outlier
    assert normal_angle(lp.plane, FLOOR) > 0.01
    fit = stabilized_support_plane(pts, lam=0.2, th1=0.01, th2=0.01, band=0.05, solver="exact")
    assert fit.converged
    assert not fit.kept[-1]
    assert np.allclose(fit.plane, FLOOR, atol=1e-9)
    assert fit.thetas[-1] < 0.01 and fit.ratios[-1] == 1.0


def test_ratio_threshold_keeps_the_loop_going() -> None:
    # th2 = 1 can never be exceeded (r <= 1): the loop runs to max_iter.
    fit = stabilized_support_plane(grid(), lam=0.5, th1=0.01, th2=1.0, band=0.05,
                                   solver="exact", max_iter=3)
    assert fit.status == "iteration_limit" and not fit.converged and fit.nit == 3
    assert np.allclose(fit.plane, FLOOR, atol=1e-9)


def test_runs_out_of_points() -> None:
    fit = stabilized_support_plane(grid(2), lam=0.9, th1=0.0, th2=0.0, band=0.05,
                                   solver="exact")
    assert fit.status == "degenerate" and "fewer than 3" in fit.message


@pytest.mark.parametrize("lam", [0.0, 1.0, -0.1, 1.5])
def test_lambda_outside_open_interval(lam: float) -> None:
    with pytest.raises(ValueError, match="lam"):
        stabilized_support_plane(grid(), lam=lam)


def test_offset_plane_is_eq_17() -> None:
    # Eq. 17 in our y-down frame: t3 -> t3 - eps * sqrt(1 + t1^2 + t2^2).
    t1, t2, t3, eps = 0.1, -0.2, 1.3, 0.015
    before = plane_from_slopes([t1, t2, t3])
    after = plane_from_slopes([t1, t2, t3 - eps * math.sqrt(1 + t1 * t1 + t2 * t2)])
    assert np.allclose(offset_plane(before, eps), after, atol=1e-15)
    # Points eps above the old plane lie on the new one.
    pts = grid()
    pts[:, 1] -= eps
    shifted = offset_plane(FLOOR, eps)
    assert np.allclose(pts @ shifted[:3] + shifted[3], 0.0, atol=1e-15)


@settings(max_examples=50, deadline=None)
@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(0.3, 3.0), st.floats(0.0, 0.1),
       st.floats(-3, 3), st.floats(-3, 3), st.floats(0.5, 6))
def test_offset_plane_shifts_heights_by_eps(t1: float, t2: float, t3: float, eps: float,
                                            x: float, y: float, z: float) -> None:
    plane = plane_from_slopes([t1, t2, t3])
    shifted = offset_plane(plane, eps)
    p = np.array([x, y, z])
    assert np.allclose(shifted[:3], plane[:3])
    assert p @ shifted[:3] + shifted[3] == pytest.approx(p @ plane[:3] + plane[3] - eps,
                                                        abs=1e-12)


def test_offset_plane_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="plane"):
        offset_plane(np.zeros(3), 0.01)
    with pytest.raises(ValueError, match="eps"):
        offset_plane(FLOOR, float("nan"))
