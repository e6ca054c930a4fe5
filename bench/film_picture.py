#!/usr/bin/env python3
"""The README's picture of a simulated film: a PLY with a per-vertex `thickness_um` (what
`boothcap_scan::write_ply_scalar` writes, e.g. tests/film.rs's raster, kept as
$CARGO_TARGET_TMPDIR/film-raster.ply) seen from above, coloured by thickness, with the target
band's outline.

    python3 bench/film_picture.py FILM.ply OUT.png [--min-um 15 --max-um 30]
"""
import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.tri as mtri  # noqa: E402
import numpy  # noqa: E402
import plyfile  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("ply")
    ap.add_argument("png")
    ap.add_argument("--min-um", type=float, default=15.0)
    ap.add_argument("--max-um", type=float, default=30.0)
    a = ap.parse_args()
    d = plyfile.PlyData.read(a.ply)
    v = d["vertex"]
    x, y, h = (numpy.asarray(v[k], dtype=float) for k in ("x", "y", "thickness_um"))
    faces = numpy.vstack(d["face"]["vertex_indices"])
    tri = mtri.Triangulation(x, y, faces)
    fig, ax = plt.subplots(figsize=(8, 6), dpi=100)
    m = ax.tripcolor(tri, h, shading="gouraud", cmap="jet", vmin=0.0, vmax=a.max_um * 1.25)
    ax.tricontour(tri, h, levels=[a.min_um, a.max_um], colors=["white", "black"], linewidths=1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    inside = h[(h >= a.min_um) & (h <= a.max_um)]
    ax.set_title(
        f"simulated dry film (white {a.min_um:g} µm, black {a.max_um:g} µm)\n"
        f"{inside.size} of {h.size} vertices in range",
        fontsize=10,
    )
    fig.colorbar(m, ax=ax, label="thickness (µm)")
    fig.tight_layout()
    fig.savefig(a.png)


if __name__ == "__main__":
    main()
