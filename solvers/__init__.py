"""Numerical core of floorlp: plain numpy in, frozen results out; no Open3D, no files, no GUI."""

from .result import STATUSES, LPResult, Status, StructuredLP, check_result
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
]
