"""Benchmark the object stage on simulated scenes with ground truth (issue 5 targets).

    .venv/bin/python scripts/bench_objects.py [--scenes 20] [--seed 0] [--repeat 7]
                                              [--floor detect|gt] [--no-dbscan] [--objects]
                                              [--occluded 0.3] [--no-speed]

Per scene: ray cast a random room (app.simulate), detect the floor (app.floor.detect_floor, or the
ground-truth plane with ``--floor gt``), segment (app.segment), project (app.floormap) and score:

* segmentation: best-match IoU per true object over the pixels with depth (a pixel without depth
  cannot be segmented; the simulator drops grazing-angle and random pixels); an object with
  >= 2000 such pixels is *recovered* when its IoU >= 0.7 (target: >= 80% of them);
* footprints, for the recovered objects, per centre estimator of app.floormap.footprint_center
  (``completed`` is FloorObject.center; ``minarea`` the same on the minimum-area rectangle, the
  estimator before footprint_rectangle): the distance (a) to the true object's whole footprint
  centre (target: within 10 cm) and (b) to the same estimator applied to the true object's visible
  part (its ground-truth pixels with a depth reading, at their clean depth, projected with the
  ground-truth plane), which isolates our segmentation and projection error from what a single
  view cannot see. Both over all recovered objects and split by whether the object touches the
  image border ("cut") or is hidden by other objects for more than ``--occluded`` of the
  silhouette it would have alone in the room (ray cast without the others);
  ``--objects`` prints every object;
* speed: median of ``--repeat`` runs of the segmentation alone (target < 100 ms at 640x480), with
  two baselines measured in the same run: ``scipy.ndimage.label`` of the non-floor mask (plain
  connected components, no depth test: the floor of what any labelling costs) and Open3D's
  ``cluster_dbscan`` on the non-floor points (the usual point-cloud alternative, one run);
  and the full pipeline from files (load, floor, segment, project, write PLY + JSON + PNG;
  target < 1 s wall).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.camera import backproject  # noqa: E402
from app.export import make_labels, write_outputs  # noqa: E402
from app.floor import FloorOptions, detect_floor  # noqa: E402
from app.floormap import (  # noqa: E402
    CENTER_METHODS,
    build_floor_map,
    completed_center,
    floor_frame,
    footprint,
    min_area_rectangle,
)
from app.io import Cloud, load_input  # noqa: E402
from app.segment import (  # noqa: E402
    evaluate_segmentation,
    plane_heights,
    segment_objects,
)
from app.simulate import random_spec, simulate_scene, write_scene  # noqa: E402


def _cloud(scene, name: str) -> Cloud:
    points, pixels = backproject(scene.depth, scene.intrinsics)
    colors = scene.color[pixels[:, 0], pixels[:, 1]].astype(np.float64) / 255.0
    return Cloud(points=points, colors=colors, pixels=pixels, depth=scene.depth,
                 color_image=scene.color, intrinsics=scene.intrinsics, name=name,
                 source=name, format="sim")


def _median_ms(fn, repeat: int, cpu: list[float] | None = None) -> float:
    """Median wall time (ms) of ``repeat`` calls; the median CPU time goes to ``cpu`` (on a
    shared machine the process's CPU time is the steadier of the two)."""
    times, cpus = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
        cpus.append((time.process_time() - c0) * 1e3)
    if cpu is not None:
        cpu.append(statistics.median(cpus))
    return statistics.median(times)


@dataclass
class ObjectRecord:
    """One true object with >= 2000 depth pixels, and how well we recovered it."""

    scene: int
    gt: int
    kind: str
    pixels: int
    iou: float
    cut: bool  # touches the image border
    occluded: float  # share of its unoccluded silhouette hidden by other objects
    range_m: float  # camera's foot to the true footprint centre
    err_full: dict[str, float] = field(default_factory=dict)  # (a) per estimator
    err_visible: dict[str, float] = field(default_factory=dict)  # (b) per estimator

    @property
    def recovered(self) -> bool:
        return self.iou >= 0.7


def _alone_pixels(spec, obj_index: int) -> int:
    """Pixels the object would cover with no other object in the room (an adapter over the
    simulator's ray caster: its public API renders noise and colour too, 20x the cost)."""
    from app.simulate import OBJECT, _Renderer

    solo = replace(spec, objects=(spec.objects[obj_index],))
    surface = _Renderer(solo).labels(spec.camera.camera_to_world(), spec.intrinsics)
    return int(np.count_nonzero(surface == OBJECT))


def _map_points(depth: np.ndarray, mask: np.ndarray, intr, frame) -> np.ndarray:
    d = np.where(mask, depth, 0.0)
    pts, _ = backproject(d, intr)
    return frame.to_map(pts)


def _lift(frame, xy: np.ndarray) -> np.ndarray:
    """Map coordinates of ``frame`` back to the camera-frame point on its floor."""
    return frame.origin + xy[0] * frame.x_axis + xy[1] * frame.y_axis


def score_objects(i: int, scene, cloud: Cloud, plane: np.ndarray, seg) -> list[ObjectRecord]:
    """Per true object with >= 2000 depth pixels: IoU, border cut, occlusion and, when
    recovered, the centre error of every estimator against (a) the true object's whole
    footprint centre and (b) the same estimator on the true object's visible pixels (clean
    depth, ground-truth plane), both in the detected floor's map frame."""
    img = np.full(scene.depth.shape, -1, dtype=np.int64)
    img[cloud.pixels[:, 0], cloud.pixels[:, 1]] = seg.instance
    score = evaluate_segmentation(img, scene.gt_instances, valid=scene.depth > 0,
                                  min_pixels=2000, iou_min=0.7)
    frame = floor_frame(plane)
    gt_frame = floor_frame(scene.gt_plane)
    out = []
    for gi, px, best, iou in zip(score.gt_ids, score.gt_pixels, score.best_ids, score.iou,
                                 strict=True):
        if px < 2000:
            continue
        m = scene.gt_instances == gi
        info = scene.objects[int(gi) - 1]
        true = frame.to_map(np.asarray(info.center_camera)[None])[0]
        alone = _alone_pixels(scene.spec, int(gi) - 1)
        rec = ObjectRecord(
            scene=i, gt=int(gi), kind=info.kind, pixels=int(px), iou=float(iou),
            cut=bool(m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any()),
            occluded=max(0.0, 1.0 - int(m.sum()) / max(alone, 1)),
            range_m=float(np.linalg.norm(true)))
        if rec.recovered:
            ours = footprint(frame.to_map(cloud.points[seg.instance == best]))
            # The pixels the sensor returned a depth for (as the IoU counts), at their clean depth.
            vis = footprint(_map_points(scene.depth_clean, m & (scene.depth > 0),
                                        scene.intrinsics, gt_frame))
            for method in METHODS:
                est, ref2 = _estimate(ours, method), _estimate(vis, method)
                ref = frame.to_map(_lift(gt_frame, ref2)[None])[0]
                rec.err_full[method] = float(np.linalg.norm(est - true))
                rec.err_visible[method] = float(np.linalg.norm(est - ref))
        out.append(rec)
    return out


METHODS = (*CENTER_METHODS, "minarea")
"""The estimators of app.floormap.footprint_center, and for comparison "minarea": the completed
centre of the minimum-area rectangle (the estimator before footprint_rectangle)."""


def _estimate(fp, method: str) -> np.ndarray:
    if method == "minarea":
        return completed_center(min_area_rectangle(fp.hull))
    return fp.estimate(method)


def _summary(errs: np.ndarray) -> str:
    if errs.size == 0:
        return "   -"
    return (f"{errs.size:4d} {100 * np.median(errs):6.1f} {100 * np.percentile(errs, 90):6.1f} "
            f"{100 * np.mean(errs <= 0.10):6.1f}%")


def report_centres(records: list[ObjectRecord], occluded_max: float, per_object: bool) -> None:
    rec = [r for r in records if r.recovered]
    if per_object:
        print(f"{'scene':>5} {'gt':>3} {'kind':<8} {'px':>6} {'iou':>5} {'cut':>3} {'occl':>5} "
              f"{'range':>5}  " + " ".join(f"{m[:5]:>5}" for m in METHODS)
              + "  | visible: " + " ".join(f"{m[:5]:>5}" for m in METHODS) + "  (cm)")
        for r in records:
            errs = " ".join(f"{100 * r.err_full[m]:5.1f}" if r.recovered else "    -"
                            for m in METHODS)
            errv = " ".join(f"{100 * r.err_visible[m]:5.1f}" if r.recovered else "    -"
                            for m in METHODS)
            print(f"{r.scene:5d} {r.gt:3d} {r.kind:<8} {r.pixels:6d} {r.iou:5.2f} "
                  f"{'yes' if r.cut else 'no':>3} {100 * r.occluded:4.0f}% {r.range_m:5.2f}  "
                  f"{errs}  |          {errv}")
        print()
    clean = [r for r in rec if not r.cut and r.occluded <= occluded_max]
    cut = [r for r in rec if r.cut]
    occl = [r for r in rec if not r.cut and r.occluded > occluded_max]
    groups = [("all recovered", rec), ("not cut, occluded <= "
                                       f"{100 * occluded_max:.0f}%", clean),
              ("cut by the image border", cut),
              (f"not cut, occluded > {100 * occluded_max:.0f}%", occl)]
    for title, key in (("(a) against the true object's whole footprint centre", "err_full"),
                       ("(b) against the same estimator on the true object's visible pixels",
                        "err_visible")):
        print(f"footprint centre error {title}")
        print(f"  {'objects':<32} {'estimator':<10} {'n':>4} {'median':>6} {'p90':>6} "
              f"{'<=10cm':>7}   (cm)")
        for name, group in groups:
            for method in METHODS:
                errs = np.array([getattr(r, key)[method] for r in group])
                label = name if method == METHODS[0] else ""
                print(f"  {label:<32} {method:<10} {_summary(errs)}")
    print(f"  (default estimator: {METHODS[0]} = FloorObject.center)")


def run(n_scenes: int, seed: int, repeat: int, floor_mode: str, dbscan: bool, *,
        per_object: bool = False, occluded_max: float = 0.3, speed: bool = True) -> int:
    import scipy.ndimage as ndi

    seg_ms, label_ms, dbscan_ms, pipe_ms = [], [], [], []
    seg_cpu: list[float] = []
    label_cpu: list[float] = []
    pipe_cpu: list[float] = []
    records: list[ObjectRecord] = []
    skipped = 0
    print(f"{'scene':>5} {'objs':>4} {'gt>=2k':>6} {'rec':>4} {'pred':>4} "
          f"{'seg ms':>7} {'label ms':>8} {'cen err cm (max)':>16}")
    for i in range(n_scenes):
        spec = random_spec(seed + i)
        scene = simulate_scene(spec)
        cloud = _cloud(scene, f"sim{seed + i}")
        if floor_mode == "gt":
            plane = scene.gt_plane
            floor = np.abs(plane_heights(cloud.points, plane)) <= 0.05
        else:
            fr = detect_floor(cloud, FloorOptions())
            plane, floor = fr.plane, fr.floor_mask
            if not np.all(np.isfinite(plane)):
                print(f"{seed + i:5d}  skipped: no floor detected ({fr.status}: {fr.message})")
                skipped += 1
                continue
        seg = segment_objects(cloud, floor, plane)
        if speed:
            seg_ms.append(_median_ms(lambda c=cloud, f=floor, p=plane: segment_objects(c, f, p),
                                     repeat, seg_cpu))
            mask_img = np.zeros(scene.depth.shape, dtype=bool)
            mask_img[cloud.pixels[:, 0], cloud.pixels[:, 1]] = ~floor
            label_ms.append(_median_ms(lambda m=mask_img: ndi.label(m, structure=np.ones((3, 3))),
                                       repeat, label_cpu))
        objs = score_objects(seed + i, scene, cloud, plane, seg)
        records += objs
        errs = [r.err_full[CENTER_METHODS[0]] for r in objs if r.recovered]
        n_rec = sum(r.recovered for r in objs)
        emax = f"{100 * max(errs):.1f}" if errs else "-"
        sm = f"{seg_ms[-1]:7.1f} {label_ms[-1]:8.1f}" if speed else f"{'-':>7} {'-':>8}"
        print(f"{seed + i:5d} {len(scene.objects):4d} {len(objs):6d} {n_rec:4d} "
              f"{seg.n_objects:4d} {sm} {emax:>16}")
        if speed and dbscan and i == 0:
            import open3d as o3d

            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points[~floor]))
            t0 = time.perf_counter()
            pc.cluster_dbscan(eps=0.08, min_points=10)
            dbscan_ms.append((time.perf_counter() - t0) * 1e3)
        if speed and i < 3:
            with tempfile.TemporaryDirectory() as tmp:
                folder = Path(tmp) / "scene"
                write_scene(scene, folder)

                def pipeline(folder=folder, tmp=tmp) -> None:
                    c = load_input(folder, warn=lambda _m: None)
                    fr = detect_floor(c, FloorOptions())
                    s = segment_objects(c, fr.floor_mask, fr.plane)
                    m = build_floor_map(c, fr.plane, s.instance, floor_mask=fr.floor_mask)
                    write_outputs(Path(tmp) / "out", c.name, cloud=c, plane=fr.plane,
                                  labels=make_labels(fr.floor_mask, s.instance),
                                  instance=s.instance, heights=fr.heights, floor_map=m)

                pipeline()  # warm-up (imports, font cache)
                pipe_ms.append(_median_ms(pipeline, max(3, repeat // 2), pipe_cpu))

    print()
    if skipped:
        print(f"{skipped} scene(s) skipped: the floor detector found no plane")
    big_total = len(records)
    big_ok = sum(r.recovered for r in records)
    rec = big_ok / big_total if big_total else float("nan")
    print(f"objects with >= 2000 px: {big_total}, recovered (IoU >= 0.7): {big_ok} "
          f"= {100 * rec:.1f}%  (target >= 80%)")
    report_centres(records, occluded_max, per_object)
    if speed:
        sm, lm = statistics.median(seg_ms), statistics.median(label_ms)
        sc, lc = statistics.median(seg_cpu), statistics.median(label_cpu)
        print(f"segmentation median wall {sm:.1f} ms, CPU {sc:.1f} ms (target < 100 ms); "
              f"ndimage.label of the mask wall {lm:.1f} ms, CPU {lc:.2f} ms; "
              f"CPU ratio {sc / lc:.1f}x")
        if dbscan_ms:
            print(f"Open3D cluster_dbscan(eps=0.08, min_points=10) on scene 0: "
                  f"{dbscan_ms[0]:.0f} ms = {dbscan_ms[0] / seg_ms[0]:.1f}x our segmentation "
                  f"of that scene")
        if pipe_ms:
            print(f"full pipeline from files (load, floor, segment, map, PLY+JSON+PNG): median "
                  f"wall {statistics.median(pipe_ms):.0f} ms, CPU "
                  f"{statistics.median(pipe_cpu):.0f} ms over {len(pipe_ms)} scenes "
                  f"(target < 1000 ms wall)")
    print(f"load average while measuring: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--floor", choices=("detect", "gt"), default="detect")
    parser.add_argument("--no-dbscan", action="store_true")
    parser.add_argument("--objects", action="store_true",
                        help="print every true object: border cut, occlusion, centre errors")
    parser.add_argument("--occluded", type=float, default=0.3,
                        help="occlusion share above which an object counts as heavily occluded")
    parser.add_argument("--no-speed", action="store_true", help="accuracy only")
    args = parser.parse_args()
    return run(args.scenes, args.seed, args.repeat, args.floor, not args.no_dbscan,
               per_object=args.objects, occluded_max=args.occluded, speed=not args.no_speed)


if __name__ == "__main__":
    sys.exit(main())
