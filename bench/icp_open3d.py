#!/usr/bin/env python3
"""`boothcap register` against Open3D's ICP on the same files, in one run.

Two inputs: PCL's bunny scans (bun0 onto bun4, 0.05 m, 50 iterations: PCL's ICP test) and a
real Kinect v1 cloud (PCL's organised frame, 271k points) registered onto a copy of itself moved
by a known transform and subsampled (written here as a binary PLY). Both tools run
point-to-point and point-to-plane (target normals: bun4.pcd's own for the bunny; for the Kinect
copy, which has none, each tool estimates them from 20 nearest neighbours), single threaded,
with the same correspondence distance and iteration cap (Open3D: relative fitness and RMSE 1e-6;
boothcap: relative RMSE 1e-6 or PCL's transformation epsilon 1e-8).

Timing: boothcap's `icp_ms` (k-d tree, normals, iterations; from its --json) against the time of
Open3D's `estimate_normals` + `registration_icp` calls; medians of --reps runs; file reading
excluded on both sides. Prints one JSON object with each figure, the two transforms' agreement,
and the ratio open3d_ms / boothcap_ms (above 1: boothcap is faster).

    pip install open3d numpy
    python3 bench/icp_open3d.py --boothcap target/release/boothcap
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import open3d as o3d  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.path.join(HERE, "..", "..", "shared", "data")


def rot(rx, ry, rz):
    """Rotation matrix from a rotation vector (Rodrigues)."""
    v = np.array([rx, ry, rz], dtype=float)
    a = np.linalg.norm(v)
    if a == 0:
        return np.eye(3)
    k = v / a
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * kx @ kx


def write_ply(path, pts):
    with open(path, "wb") as f:
        f.write(
            (
                "ply\nformat binary_little_endian 1.0\nelement vertex %d\n"
                "property float x\nproperty float y\nproperty float z\nend_header\n" % len(pts)
            ).encode()
        )
        f.write(pts.astype("<f4").tobytes())


def boothcap_run(exe, src, dst, max_dist, max_iter, p2l, reps):
    args = [exe, "register", src, dst, "--max-dist", str(max_dist), "--max-iter", str(max_iter), "--json"]
    if p2l:
        args.append("--point-to-plane")
    times, last = [], None
    for _ in range(reps):
        out = subprocess.run(args, check=True, capture_output=True, text=True).stdout
        last = json.loads(out)
        times.append(last["icp_ms"])
    return statistics.median(times), last


def open3d_run(src, dst, max_dist, max_iter, p2l, reps, estimate_normals):
    # Open3D keeps the NaN points of an organised cloud (and counts them in its fitness); boothcap
    # drops them on reading, so drop them here too.
    s = o3d.io.read_point_cloud(src).remove_non_finite_points()
    times, res = [], None
    for _ in range(reps):
        t = o3d.io.read_point_cloud(dst).remove_non_finite_points()
        start = time.perf_counter()
        if p2l and (estimate_normals or not t.has_normals()):
            t.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
        est = (
            o3d.pipelines.registration.TransformationEstimationPointToPlane()
            if p2l
            else o3d.pipelines.registration.TransformationEstimationPointToPoint()
        )
        crit = o3d.pipelines.registration.ICPConvergenceCriteria(
            relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=max_iter
        )
        res = o3d.pipelines.registration.registration_icp(s, t, max_dist, np.eye(4), est, crit)
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times), res, len(s.points), len(t.points)


def angle_deg(a, b):
    d = np.asarray(a)[:3, :3] @ np.asarray(b)[:3, :3].T
    return float(np.degrees(np.arccos(np.clip((np.trace(d) - 1) / 2, -1, 1))))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--boothcap", default=os.path.join(HERE, "..", "target", "release", "boothcap"))
    ap.add_argument("--reps", type=int, default=5)
    a = ap.parse_args()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    tmp = tempfile.mkdtemp()
    kinect = os.path.join(DATA, "pcl-kinect-v1", "frame_20121214T142255.814212_cloud.pcd")
    k = np.asarray(o3d.io.read_point_cloud(kinect).points)
    k = k[np.isfinite(k).all(axis=1)]
    true_t = np.eye(4)
    true_t[:3, :3] = rot(0.01, 0.02, -0.01)
    true_t[:3, 3] = [0.02, 0.01, -0.015]
    moved = (k[::4] @ true_t[:3, :3].T) + true_t[:3, 3]
    moved_path = os.path.join(tmp, "kinect_moved.ply")
    write_ply(moved_path, moved)
    cases = [
        ("bunny", os.path.join(DATA, "registration", "bun0.pcd"), os.path.join(DATA, "registration", "bun4.pcd"), 0.05, 50, None),
        ("kinect", kinect, moved_path, 0.05, 50, true_t),
    ]
    out = {"open3d_version": o3d.__version__, "threads": os.environ.get("OMP_NUM_THREADS"), "cases": []}
    for name, src, dst, md, mi, truth in cases:
        for p2l in (False, True):
            b_ms, b = boothcap_run(a.boothcap, src, dst, md, mi, p2l, a.reps)
            o_ms, o, ns, nt = open3d_run(src, dst, md, mi, p2l, a.reps, estimate_normals=(name == "kinect"))
            bt = np.array(b["transform"])
            ot = np.asarray(o.transformation)
            row = {
                "case": name,
                "method": "point_to_plane" if p2l else "point_to_point",
                "source_points": ns,
                "target_points": nt,
                "boothcap_ms": round(b_ms, 3),
                "open3d_ms": round(o_ms, 3),
                "ratio_open3d_over_boothcap": round(o_ms / b_ms, 2),
                "boothcap": {"rmse_m": b["rmse_m"], "fitness": b["fitness"], "iterations": b["iterations"]},
                "open3d": {"rmse_m": o.inlier_rmse, "fitness": o.fitness},
                "agreement": {
                    "rotation_deg": round(angle_deg(bt, ot), 5),
                    "translation_m": float(np.linalg.norm(bt[:3, 3] - ot[:3, 3])),
                },
            }
            if truth is not None:
                row["boothcap_error"] = {"rotation_deg": angle_deg(bt, truth), "translation_m": float(np.linalg.norm(bt[:3, 3] - truth[:3, 3]))}
                row["open3d_error"] = {"rotation_deg": angle_deg(ot, truth), "translation_m": float(np.linalg.norm(ot[:3, 3] - truth[:3, 3]))}
            out["cases"].append(row)
    json.dump(out, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
