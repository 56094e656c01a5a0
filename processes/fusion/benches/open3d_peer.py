#!/usr/bin/env python3
"""Open3D peer of `cargo bench -p fusion --bench integrate`.

Integrates a folder in the 7-Scenes layout (frame-XXXXXX.depth.png in millimetres,
frame-XXXXXX.pose.txt camera-to-world, camera-intrinsics.txt) into
open3d.pipelines.integration.ScalableTSDFVolume and times `integrate` per frame and
`extract_triangle_mesh` (CPU time of the calling thread). Run it single-threaded (OMP_NUM_THREADS=1) for a one-thread
comparison. Prints one JSON line: {"integrate_ms", "mesh_ms", "triangles", "vertices",
"open3d_version", "frames"}; exits 2 with {"error": ...} when Open3D is missing or integrates
nothing.
"""

import argparse
import glob
import json
import os
import sys
import time


def fail(reason):
    print(json.dumps({"error": reason}))
    sys.exit(2)


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", required=True)
    ap.add_argument("--voxel", type=float, default=0.005)
    ap.add_argument("--trunc", type=float, default=0.02)
    ap.add_argument("--max-depth", type=float, default=3.0)
    ap.add_argument("--repeat", type=int, default=2, help="passes over the frames; the fastest counts")
    args = ap.parse_args()
    try:
        import numpy as np
        import open3d as o3d
    except Exception as e:  # noqa: BLE001
        fail(f"cannot import open3d/numpy: {e}")
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    k = np.loadtxt(os.path.join(args.frames, "camera-intrinsics.txt"))
    paths = sorted(glob.glob(os.path.join(args.frames, "frame-*.depth.png")))
    if not paths:
        fail(f"no frames in {args.frames}")
    depths, extrinsics = [], []
    for p in paths:
        depths.append(o3d.io.read_image(p))
        pose = np.loadtxt(p.replace(".depth.png", ".pose.txt"))
        extrinsics.append(np.linalg.inv(pose))  # world -> camera
    h, w = np.asarray(depths[0]).shape
    intr = o3d.camera.PinholeCameraIntrinsic(w, h, k[0, 0], k[1, 1], k[0, 2], k[1, 2])
    color = o3d.geometry.Image(np.full((h, w, 3), 128, dtype=np.uint8))
    rgbds = [
        o3d.geometry.RGBDImage.create_from_color_and_depth(
            color, d, depth_scale=1000.0, depth_trunc=args.max_depth, convert_rgb_to_intensity=False
        )
        for d in depths
    ]
    best_integrate, best_mesh, mesh = None, None, None
    wall_integrate = []
    for _ in range(max(1, args.repeat)):
        vol = o3d.pipelines.integration.ScalableTSDFVolume(
            voxel_length=args.voxel,
            sdf_trunc=args.trunc,
            color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
        )
        # CPU time of this thread (OMP_NUM_THREADS=1: Open3D works in it), as the Rust side.
        t0, w0 = time.thread_time(), time.perf_counter()
        for rgbd, ext in zip(rgbds, extrinsics):
            vol.integrate(rgbd, intr, ext)
        integrate_ms = (time.thread_time() - t0) * 1000.0 / len(rgbds)
        wall_integrate.append((time.perf_counter() - w0) * 1000.0 / len(rgbds))
        t0 = time.thread_time()
        mesh = vol.extract_triangle_mesh()
        mesh_ms = (time.thread_time() - t0) * 1000.0
        best_integrate = integrate_ms if best_integrate is None else min(best_integrate, integrate_ms)
        best_mesh = mesh_ms if best_mesh is None else min(best_mesh, mesh_ms)
    if mesh is None or len(mesh.triangles) == 0:
        fail(f"Open3D {o3d.__version__} produced an empty mesh (its TSDF integrated nothing)")
    print(
        json.dumps(
            {
                "integrate_ms": best_integrate,
                "mesh_ms": best_mesh,
                "triangles": len(mesh.triangles),
                "vertices": len(mesh.vertices),
                "open3d_version": o3d.__version__,
                "frames": len(rgbds),
                "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
                "wall_integrate_ms": wall_integrate,
                "clock": "thread CPU time",
            }
        )
    )


if __name__ == "__main__":
    main()
