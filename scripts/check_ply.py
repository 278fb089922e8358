#!/usr/bin/env python3
"""Reads mesh and point cloud files with trimesh (a reader independent of nerf-rs) and checks
them: finite vertices, every face index valid, a colour per vertex. Prints one JSON line per
file: {"file", "kind", "vertices", "faces", "colours"}; exits 1 on the first bad file.

    python3 scripts/check_ply.py mesh.ply points.ply mesh.obj
"""
import json
import sys

import numpy as np
import trimesh


def check(path):
    loaded = trimesh.load(path, process=False)
    vertices = np.asarray(loaded.vertices)
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3), dtype=np.int64)))
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise ValueError(f"{path}: no vertices ({vertices.shape})")
    if not np.isfinite(vertices).all():
        raise ValueError(f"{path}: a vertex is not finite")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ValueError(f"{path}: a face index is outside 0..{len(vertices)}")
    if isinstance(loaded, trimesh.PointCloud):
        colours = loaded.colors
    else:
        colours = loaded.visual.vertex_colors if loaded.visual.kind == "vertex" else None
    has_colours = colours is not None and len(colours) == len(vertices)
    return {
        "file": path,
        "kind": type(loaded).__name__,
        "vertices": int(len(vertices)),
        "faces": int(len(faces)),
        "colours": bool(has_colours),
    }


def main():
    if len(sys.argv) < 2:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    for path in sys.argv[1:]:
        try:
            print(json.dumps(check(path)))
        except Exception as e:  # report any reader failure as a bad file
            print(f"error: {e}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
