#!/usr/bin/env python3
"""Times boothcap's tracker against its peers on the same inputs, in one run on one machine.

`boothcap bench tracker --dump DIR` writes the inputs (a 1920x1080 BGRA frame with one marker and
a 512x424 depth map); this script times, single threaded,
  - OpenCV: cvtColor BGRA->BGR->HSV, inRange, moments (the seed thesis' tracker), and
  - Open3D: PointCloud.create_from_depth_image, crop to the same box, voxel_down_sample(2 cm),
then runs `boothcap bench tracker --json` and prints one JSON object with every figure and the
ratios (peer time / boothcap time; above 1 means boothcap is faster).

Usage: python3 bench/peers.py [--boothcap PATH] [--reps N]
"""

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

# One thread for every peer, set before the libraries start their thread pools.
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import numpy as np  # noqa: E402


def median_ms(fn, reps):
    fn()
    samples = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t) * 1e3)
    return statistics.median(samples)


def time_opencv(frame, meta, reps):
    import cv2

    cv2.setNumThreads(1)
    m = meta["marker"]
    lo = np.array([m["h"][0], m["s"][0], m["v"][0]], np.uint8)
    hi = np.array([m["h"][1], m["s"][1], m["v"][1]], np.uint8)

    def step():
        bgr = cv2.cvtColor(frame, cv2.COLOR_BGRA2BGR)
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        mask = cv2.inRange(hsv, lo, hi)
        return cv2.moments(mask, binaryImage=True)

    mo = step()
    u, v = mo["m10"] / mo["m00"], mo["m01"] / mo["m00"]
    cu, cv_ = m["centre_px"]
    return {
        "opencv_ms": median_ms(step, reps),
        "opencv_version": cv2.__version__,
        "opencv_centroid_error_px": float(np.hypot(u - cu, v - cv_)),
    }


def time_open3d(depth, meta, reps):
    import open3d as o3d

    k = meta["depth"]["intrinsics"]
    intr = o3d.camera.PinholeCameraIntrinsic(
        k["width"], k["height"], k["fx"], k["fy"], k["cx"], k["cy"]
    )
    image = o3d.geometry.Image(depth)
    box = o3d.geometry.AxisAlignedBoundingBox(
        np.array(meta["crop_min_m"], float), np.array(meta["crop_max_m"], float)
    )
    scale = 1.0 / meta["depth"]["metres_per_unit"]
    voxel = meta["voxel_m"]

    def step():
        pcd = o3d.geometry.PointCloud.create_from_depth_image(
            image, intr, depth_scale=scale, depth_trunc=1e6
        )
        return pcd.crop(box).voxel_down_sample(voxel)

    down = step()
    return {
        "open3d_ms": median_ms(step, reps),
        "open3d_version": o3d.__version__,
        "open3d_voxels": len(down.points),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boothcap", default=shutil.which("boothcap") or "target/release/boothcap")
    ap.add_argument("--reps", type=int, default=50)
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(
            [args.boothcap, "bench", "tracker", "--json", "--reps", "1", "--dump", tmp],
            check=True, stdout=subprocess.DEVNULL,
        )
        frame = np.load(os.path.join(tmp, "frame_bgra.npy"))
        depth = np.load(os.path.join(tmp, "depth_u16.npy"))
        with open(os.path.join(tmp, "inputs.json")) as f:
            meta = json.load(f)

    out = {}
    print("timing OpenCV...", file=sys.stderr)
    try:
        out.update(time_opencv(frame, meta, args.reps))
    except ImportError as e:
        out["opencv_error"] = f"not installed: {e}"
    print("timing Open3D...", file=sys.stderr)
    try:
        out.update(time_open3d(depth, meta, args.reps))
    except ImportError as e:
        out["open3d_error"] = f"not installed: {e}"
    print("timing boothcap...", file=sys.stderr)
    ours = json.loads(
        subprocess.run(
            [args.boothcap, "bench", "tracker", "--json", "--reps", str(args.reps)],
            check=True, capture_output=True, text=True,
        ).stdout
    )
    out["boothcap"] = ours
    if "opencv_ms" in out:
        out["opencv_over_full_frame"] = out["opencv_ms"] / ours["full_frame_ms"]
        out["opencv_over_full_frame_dense"] = out["opencv_ms"] / ours["full_frame_dense_ms"]
        out["opencv_over_window"] = out["opencv_ms"] / ours["window_ms"]
    if "open3d_ms" in out:
        out["open3d_over_cloud"] = out["open3d_ms"] / ours["cloud_ms"]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
