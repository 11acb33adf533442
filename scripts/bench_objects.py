"""Benchmark the object stage on simulated scenes with ground truth (issue 5 targets).

    .venv/bin/python scripts/bench_objects.py [--scenes 20] [--seed 0] [--repeat 7]
                                              [--floor detect|gt] [--no-dbscan]

Per scene: ray cast a random room (app.simulate), detect the floor (app.floor.detect_floor, or the
ground-truth plane with ``--floor gt``), segment (app.segment), project (app.floormap) and score:

* segmentation: best-match IoU per true object over the pixels with depth (a pixel without depth
  cannot be segmented; the simulator drops grazing-angle and random pixels); an object with
  >= 2000 such pixels is *recovered* when its IoU >= 0.7 (target: >= 80% of them);
* footprints: distance between the map centroid of the best-matching region and the true footprint
  centre (target: within 10 cm), for the recovered objects;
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
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.camera import backproject  # noqa: E402
from app.export import make_labels, write_outputs  # noqa: E402
from app.floor import FloorOptions, detect_floor  # noqa: E402
from app.floormap import build_floor_map, floor_frame  # noqa: E402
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


def run(n_scenes: int, seed: int, repeat: int, floor_mode: str, dbscan: bool) -> int:
    import scipy.ndimage as ndi

    rows = []
    seg_ms, label_ms, dbscan_ms, pipe_ms = [], [], [], []
    seg_cpu: list[float] = []
    label_cpu: list[float] = []
    pipe_cpu: list[float] = []
    cen_err, mean_err, obb_err, hull_err = [], [], [], []
    inside: list[bool] = []  # the object does not touch the image border
    big_total = big_ok = skipped = 0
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
        seg_ms.append(_median_ms(lambda c=cloud, f=floor, p=plane: segment_objects(c, f, p),
                                 repeat, seg_cpu))
        mask_img = np.zeros(scene.depth.shape, dtype=bool)
        mask_img[cloud.pixels[:, 0], cloud.pixels[:, 1]] = ~floor
        label_ms.append(_median_ms(lambda m=mask_img: ndi.label(m, structure=np.ones((3, 3))),
                                   repeat, label_cpu))
        img = np.full(scene.depth.shape, -1, dtype=np.int64)
        img[cloud.pixels[:, 0], cloud.pixels[:, 1]] = seg.instance
        score = evaluate_segmentation(img, scene.gt_instances, valid=scene.depth > 0,
                                      min_pixels=2000, iou_min=0.7)
        fmap = build_floor_map(cloud, plane, seg.instance)
        frame = floor_frame(plane)
        by_id = {o.id: o for o in fmap.objects}
        errs = []
        for gi, px, best, iou in zip(score.gt_ids, score.gt_pixels, score.best_ids, score.iou,
                                     strict=True):
            if px < 2000:
                continue
            big_total += 1
            if iou < 0.7:
                continue
            big_ok += 1
            info = scene.objects[int(gi) - 1]
            true = frame.to_map(np.asarray(info.center_camera)[None])[0]
            obj = by_id[int(best)]
            errs.append(float(np.linalg.norm(obj.center - true)))
            m = scene.gt_instances == gi
            inside.append(not (m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any()))
            cen_err.append(errs[-1])
            hull_err.append(float(np.linalg.norm(obj.centroid - true)))
            mean_err.append(float(np.linalg.norm(obj.mean - true)))
            obb_err.append(float(np.linalg.norm(obj.obb.center - true)))
        n_big = int(np.count_nonzero(score.gt_pixels >= 2000))
        n_rec = int(np.count_nonzero((score.gt_pixels >= 2000) & (score.iou >= 0.7)))
        rows.append((i, len(scene.objects), n_big, n_rec))
        emax = f"{100 * max(errs):.1f}" if errs else "-"
        print(f"{seed + i:5d} {len(scene.objects):4d} {n_big:6d} {n_rec:4d} {seg.n_objects:4d} "
              f"{seg_ms[-1]:7.1f} {label_ms[-1]:8.1f} {emax:>16}")
        if dbscan and i == 0:
            import open3d as o3d

            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points[~floor]))
            t0 = time.perf_counter()
            pc.cluster_dbscan(eps=0.08, min_points=10)
            dbscan_ms.append((time.perf_counter() - t0) * 1e3)
        if i < 3:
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
    rec = big_ok / big_total if big_total else float("nan")
    print(f"objects with >= 2000 px: {big_total}, recovered (IoU >= 0.7): {big_ok} "
          f"= {100 * rec:.1f}%  (target >= 80%)")
    if cen_err:
        ce = np.array(cen_err)
        print(f"footprint centre error (FloorObject.center) over {ce.size} recovered objects: "
              f"median "
              f"{100 * np.median(ce):.1f} cm, 90th pct {100 * np.percentile(ce, 90):.1f} cm, "
              f"max {100 * ce.max():.1f} cm, within 10 cm: {100 * np.mean(ce <= 0.10):.1f}%")
        ins = np.array(inside)
        if ins.any():
            print(f"  of those not cut by the image border ({int(ins.sum())}): median "
                  f"{100 * np.median(ce[ins]):.1f} cm, within 10 cm "
                  f"{100 * np.mean(ce[ins] <= 0.10):.1f}%; cut by the border "
                  f"({int((~ins).sum())}): within 10 cm {100 * np.mean(ce[~ins] <= 0.10):.1f}%")
        me, oe, he = np.array(mean_err), np.array(obb_err), np.array(hull_err)
        print(f"  (alternatives: visible-hull centroid median {100 * np.median(he):.1f} cm, "
              f"within 10 cm {100 * np.mean(he <= 0.1):.1f}%;\n"
              f"   point mean median {100 * np.median(me):.1f} cm, within 10 cm "
              f"{100 * np.mean(me <= 0.1):.1f}%; OBB centre median {100 * np.median(oe):.1f} cm, "
              f"within 10 cm {100 * np.mean(oe <= 0.1):.1f}%)")
    sm, lm = statistics.median(seg_ms), statistics.median(label_ms)
    sc, lc = statistics.median(seg_cpu), statistics.median(label_cpu)
    print(f"segmentation median wall {sm:.1f} ms, CPU {sc:.1f} ms (target < 100 ms); "
          f"ndimage.label of the mask wall {lm:.1f} ms, CPU {lc:.2f} ms; CPU ratio {sc / lc:.1f}x")
    if dbscan_ms:
        print(f"Open3D cluster_dbscan(eps=0.08, min_points=10) on scene 0: {dbscan_ms[0]:.0f} ms "
              f"= {dbscan_ms[0] / seg_ms[0]:.1f}x our segmentation of that scene")
    if pipe_ms:
        print(f"full pipeline from files (load, floor, segment, map, PLY+JSON+PNG): median "
              f"wall {statistics.median(pipe_ms):.0f} ms, CPU {statistics.median(pipe_cpu):.0f} ms "
              f"over {len(pipe_ms)} scenes (target < 1000 ms wall)")
    print(f"load average while measuring: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--floor", choices=("detect", "gt"), default="detect")
    parser.add_argument("--no-dbscan", action="store_true")
    args = parser.parse_args()
    return run(args.scenes, args.seed, args.repeat, args.floor, not args.no_dbscan)


if __name__ == "__main__":
    sys.exit(main())
