"""scripts/bench_objects.py's scoring on planted scenes (the benchmark's own arithmetic)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_objects",
                                                  ROOT / "scripts" / "bench_objects.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_objects"] = module
    spec.loader.exec_module(module)
    return module


def _scored(bench, objects, camera):
    from app.segment import plane_heights, segment_objects
    from app.simulate import Room, SceneSpec, simulate_scene

    scene = simulate_scene(SceneSpec(room=Room(5.0, 6.0, 2.7), camera=camera, objects=objects,
                                     seed=2))
    cloud = bench._cloud(scene, "t")
    plane = scene.gt_plane
    seg = segment_objects(cloud, np.abs(plane_heights(cloud.points, plane)) <= 0.05, plane)
    return scene, bench.score_objects(0, scene, cloud, plane, seg)


def test_a_box_in_full_view_scores_near_zero_on_both_measures(bench) -> None:
    """A box 2 m ahead, in full view, nothing in front: recovered, not cut, not occluded, and
    its centre within a few centimetres of both the true footprint centre (a) and the same
    estimator on its clean visible part (b); the mean of its points (the camera side) is
    visibly off (a) but is its own reference in (b)."""
    from app.simulate import CameraPose, Placed

    _, recs = _scored(bench, (Placed("box", 2.5, 2.6, 30.0, (0.5, 0.4, 0.5)),),
                      CameraPose(2.5, 0.5, 1.3, 90.0, 25.0))
    (rec,) = [r for r in recs if r.kind == "box"]
    assert rec.recovered and not rec.cut and rec.occluded < 0.05 and not rec.person
    assert rec.err_full["completed"] < 0.04 and rec.err_visible["completed"] < 0.04
    assert rec.err_full["mean"] > 0.08 > rec.err_visible["mean"]


def test_a_person_is_flagged_and_scored_by_its_person_centre(bench) -> None:
    from app.simulate import CameraPose, Placed

    _, recs = _scored(bench, (Placed("person", 2.7, 3.2, 0.0, (0.47, 0.28, 1.75)),),
                      CameraPose(2.5, 0.5, 1.3, 90.0, 15.0))
    (rec,) = [r for r in recs if r.kind == "person"]
    assert rec.recovered and rec.person
    assert rec.err_full["completed"] < 0.04 < rec.err_full["obb"]
    assert rec.err_visible["completed"] < 0.04
