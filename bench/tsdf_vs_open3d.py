#!/usr/bin/env python3
"""boothcap's TSDF integration and marching cubes against Open3D's (CPU), in one run.

`boothcap bench tsdf` renders the simulator's hand-held scan, fuses it at the true poses, times
each integration and the meshing, scores its mesh against the true surface and writes the masked
depth frames (.npy, millimetres), intrinsics, poses and its volume's grid to a folder. This script
then integrates exactly those frames at exactly those poses with Open3D's `UniformTSDFVolume` on
the same grid (same voxel size, truncation, origin and extent), times each `integrate` call
alone and `extract_triangle_mesh` separately, and has boothcap score Open3D's vertices with the
same function. Both sides run on the same `--threads` cores (CPU affinity, OMP_NUM_THREADS).

    pip install open3d numpy
    cargo build --release
    python3 bench/tsdf_vs_open3d.py --boothcap target/release/boothcap [--frames 40] [--threads 2]

Progress goes to stderr, a table to stderr at the end, one JSON object to stdout.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time


def log(*a, **kw):
    print(*a, file=sys.stderr, flush=True, **kw)


def median(v):
    s = sorted(v)
    return s[len(s) // 2]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--boothcap", default="target/release/boothcap")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--voxel-m", type=float, default=0.004)
    ap.add_argument("--threads", type=int, default=len(os.sched_getaffinity(0)))
    ap.add_argument("--dir", help="keep the inputs and meshes here (default: a temporary folder)")
    args = ap.parse_args()

    # The same cores for both sides, set before Open3D (OpenMP) loads; boothcap's threads follow
    # the affinity it inherits.
    cores = sorted(os.sched_getaffinity(0))[: max(1, args.threads)]
    os.sched_setaffinity(0, cores)
    os.environ["OMP_NUM_THREADS"] = str(len(cores))
    import numpy as np
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    tmp = None
    if args.dir:
        work = args.dir
        os.makedirs(work, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="tsdf-bench-")
        work = tmp.name

    common = ["bench", "tsdf", "--dir", work, "--frames", str(args.frames)]
    log(f"boothcap bench tsdf ({args.frames} frames, {args.voxel_m * 1e3:g} mm voxels, "
        f"{len(cores)} cores) …")
    out = subprocess.run(
        [args.boothcap, *common, "--voxel-m", str(args.voxel_m), "--json"],
        check=True, stdout=subprocess.PIPE, text=True,
    )
    bc = json.loads(out.stdout)
    with open(os.path.join(work, "inputs.json")) as f:
        inputs = json.load(f)
    k = inputs["intrinsics"]
    intrinsic = o3d.camera.PinholeCameraIntrinsic(
        k["width"], k["height"], k["fx"], k["fy"], k["cx"], k["cy"])
    # Frames prepared before the clock starts, as boothcap's are.
    blank = o3d.geometry.Image(np.zeros((k["height"], k["width"], 3), np.uint8))
    frames = []
    for name in inputs["depth_files"]:
        depth = o3d.geometry.Image(np.ascontiguousarray(np.load(os.path.join(work, name))))
        frames.append(o3d.geometry.RGBDImage.create_from_color_and_depth(
            blank, depth, depth_scale=inputs["depth_scale"],
            depth_trunc=inputs["max_depth_m"], convert_rgb_to_intensity=False))
    extrinsics = [np.array(m, dtype=np.float64).reshape(4, 4) for m in inputs["camera_from_world"]]
    g = inputs["open3d_volume"]
    integration = o3d.pipelines.integration
    volumes = {
        "uniform": lambda: integration.UniformTSDFVolume(
            length=g["length_m"], resolution=g["resolution"], sdf_trunc=g["sdf_trunc_m"],
            color_type=integration.TSDFVolumeColorType.NoColor,
            origin=np.array(g["origin_m"], dtype=np.float64)),
    }
    results = {}
    for kind, make in volumes.items():
        vol = make()
        times = []
        for i, (rgbd, ext) in enumerate(zip(frames, extrinsics)):
            log(f"\ropen3d {kind}: integrating frame {i + 1}/{len(frames)}", end="")
            t = time.perf_counter()
            vol.integrate(rgbd, intrinsic, ext)
            times.append((time.perf_counter() - t) * 1e3)
        log()
        t = time.perf_counter()
        mesh = vol.extract_triangle_mesh()
        mesh_ms = (time.perf_counter() - t) * 1e3
        o3d.io.write_triangle_mesh(os.path.join(work, f"open3d_{kind}.ply"), mesh)
        verts = os.path.join(work, f"open3d_{kind}.f32")
        np.asarray(mesh.vertices, dtype="<f4").tofile(verts)
        scored = subprocess.run([args.boothcap, *common, "--score", verts],
                                check=True, stdout=subprocess.PIPE, text=True)
        results[kind] = {
            "integrate_ms_per_frame_mean": sum(times) / len(times),
            "integrate_ms_per_frame_median": median(times),
            "mesh_ms": mesh_ms,
            "triangles": len(mesh.triangles),
            "distance_to_truth": json.loads(scored.stdout),
        }
        del vol

    b_int = bc["integrate_ms_per_frame_median"]
    report = {
        "frames": bc["frames"], "poses": bc["poses"], "cores": len(cores),
        "voxel_m": bc["voxel_m"], "truncation_m": bc["truncation_m"], "dims": bc["dims"],
        "open3d_version": o3d.__version__,
        "boothcap": {k: bc[k] for k in ("integrate_ms_per_frame_mean",
                                        "integrate_ms_per_frame_median", "mesh_ms",
                                        "triangles", "distance_to_truth")},
        "open3d": results,
        "ratio_open3d_over_boothcap": {
            kind: {"integrate": r["integrate_ms_per_frame_median"] / b_int,
                   "mesh": r["mesh_ms"] / bc["mesh_ms"]}
            for kind, r in results.items()},
    }
    rows = [("boothcap TsdfVolume", bc)] + [(f"Open3D {kind.capitalize()}TSDFVolume", r)
                                            for kind, r in results.items()]
    log(f"\n{bc['frames']} frames, {bc['voxel_m'] * 1e3:g} mm voxels, truncation "
        f"{bc['truncation_m'] * 1e3:g} mm, {len(cores)} cores, Open3D {o3d.__version__}")
    log("| | integrate ms/frame (median) | marching cubes ms | vertices | RMS to truth mm "
        "| median mm | p95 mm |")
    log("|---|---|---|---|---|---|---|")
    for name, r in rows:
        d = r["distance_to_truth"]
        log(f"| {name} | {r['integrate_ms_per_frame_median']:.1f} | {r['mesh_ms']:.0f} | "
            f"{d['vertices']} | {d['rms_m'] * 1e3:.3f} | {d['median_m'] * 1e3:.3f} | "
            f"{d['p95_m'] * 1e3:.3f} |")
    print(json.dumps(report, indent=1))
    if tmp:
        tmp.cleanup()


if __name__ == "__main__":
    main()
