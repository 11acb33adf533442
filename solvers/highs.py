"""HiGHS (``highspy``) as the reference LP backend; models are passed directly, not via scipy."""

from __future__ import annotations

import os
import sys
import time

import highspy
import numpy as np

from .result import LPResult, Status, failed

_MODEL_STATUS: dict[str, Status] = {
    "kOptimal": "optimal",
    "kInfeasible": "infeasible",
    "kUnbounded": "unbounded",
    "kUnboundedOrInfeasible": "unbounded",
    "kIterationLimit": "iteration_limit",
    "kTimeLimit": "iteration_limit",
}


_banner_shown = False


def _new_highs() -> highspy.Highs:
    global _banner_shown
    if not _banner_shown:
        # HiGHS prints its banner on stdout when the first instance is made, before any option can
        # silence it; stdout carries our JSON, so the first construction writes to /dev/null.
        sys.stdout.flush()
        saved = os.dup(1)
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, 1)
            h = highspy.Highs()
        finally:
            os.dup2(saved, 1)
            os.close(saved)
            os.close(devnull)
        _banner_shown = True
    else:
        h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    # One thread keeps the answer independent of the machine's core count.
    h.setOptionValue("threads", 1)
    h.setOptionValue("random_seed", 0)
    return h


def _status_of(h: highspy.Highs) -> Status:
    name = h.modelStatusToString(h.getModelStatus())
    for key, status in _MODEL_STATUS.items():
        if h.getModelStatus() == getattr(highspy.HighsModelStatus, key):
            return status
    return "numerical_error" if name else "numerical_error"


def lowest_plane_over_centroid(xz: np.ndarray, y: np.ndarray, *, tol: float = 1e-9,
                               initial: int = 512, batch: int = 2048,
                               max_rounds: int = 100) -> LPResult:
    """Minimise ``t3`` s.t. ``t1 x_i + t2 z_i + t3 >= y_i`` for all i, by row generation.

    ``xz`` must be centred (mean zero), so ``t3`` is the plane's height over the centroid and the
    objective is eq. 8 up to the constant ``m``. The model starts from a strided subset plus the
    extreme points and adds the ``batch`` most violated points per round; it stops when no point is
    below the plane by more than ``tol``: the result is then the exact optimum of the full LP.
    """
    start = time.perf_counter()
    m = y.shape[0]
    stride = max(1, m // initial)
    seed = np.unique(np.concatenate([
        np.arange(0, m, stride),
        [int(np.argmax(y)), int(np.argmin(xz[:, 0])), int(np.argmax(xz[:, 0])),
         int(np.argmin(xz[:, 1])), int(np.argmax(xz[:, 1]))],
    ]))
    h = _new_highs()
    inf = highspy.kHighsInf
    h.addVars(3, np.full(3, -inf), np.full(3, inf))
    h.changeColsCost(3, np.arange(3, dtype=np.int32), np.array([0.0, 0.0, 1.0]))
    in_model = np.zeros(m, dtype=bool)

    def add_rows(idx: np.ndarray) -> None:
        k = idx.size
        starts = np.arange(0, 3 * k, 3, dtype=np.int32)
        cols = np.tile(np.array([0, 1, 2], dtype=np.int32), k)
        vals = np.column_stack([xz[idx, 0], xz[idx, 1], np.ones(k)]).ravel()
        h.addRows(k, y[idx], np.full(k, inf), 3 * k, starts, cols, vals)
        in_model[idx] = True

    add_rows(seed)
    iterations = 0
    for rounds in range(1, max_rounds + 1):
        h.run()
        iterations += int(h.getInfo().simplex_iteration_count)
        status = _status_of(h)
        if status == "unbounded" and not in_model.all():
            # The subset's (x, z) hull misses the centroid: add more of the cloud.
            add_rows(np.flatnonzero(~in_model)[:: max(1, m // (4 * initial))][: 4 * batch])
            continue
        if status != "optimal":
            return failed(3, status, f"HiGHS: {h.modelStatusToString(h.getModelStatus())}",
                          solver="highs", nit=iterations,
                          time_ms=(time.perf_counter() - start) * 1e3)
        t = np.asarray(h.getSolution().col_value, dtype=np.float64)
        violation = y - (t[0] * xz[:, 0] + t[1] * xz[:, 1] + t[2])
        worst = float(violation.max())
        if worst <= tol:
            return LPResult(t, float(t[2]), "optimal",
                            f"HiGHS row generation: {rounds} rounds, {int(in_model.sum())} rows",
                            iterations, (time.perf_counter() - start) * 1e3, "highs", gap=0.0)
        violated = np.flatnonzero((violation > tol) & ~in_model)
        if violated.size == 0:
            return failed(3, "numerical_error",
                          f"HiGHS left rows violated by {worst:.3g}", solver="highs",
                          nit=iterations, time_ms=(time.perf_counter() - start) * 1e3)
        if violated.size > batch:
            violated = violated[np.argpartition(-violation[violated], batch)[:batch]]
        add_rows(np.sort(violated))
    return failed(3, "iteration_limit", f"no convergence in {max_rounds} rounds", solver="highs",
                  nit=iterations, time_ms=(time.perf_counter() - start) * 1e3)
