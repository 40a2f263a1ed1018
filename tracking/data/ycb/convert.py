"""How the meshes in this folder were made from the YCB scans (run once by a maintainer).

``python tracking/data/ycb/convert.py /path/to/ycb`` reads ``<id>.ply`` (YCB google_16k
``nontextured.ply``, about 16k faces), simplifies each to 4000 triangles with Open3D's quadric
decimation and writes a binary PLY (vertices + faces only, YCB's own coordinates, metres).
The windex scan lacks the bottle's neck (the sprayer head floats 1.6 cm above the bottle): a
cylinder (radius 11 mm, centred under the head) is merged in with Open3D's boolean union.
"""

from __future__ import annotations

import sys
from pathlib import Path

MESHES = ("025_mug", "065-a_cups", "006_mustard_bottle", "048_hammer", "022_windex_bottle")
TARGET_FACES = 4000


def _add_windex_neck(tm):  # -> trimesh.Trimesh
    import numpy as np
    import open3d as o3d
    import trimesh

    z0, z1, r, centre = 0.180, 0.212, 0.011, (0.018, 0.011)
    neck = o3d.t.geometry.TriangleMesh.create_cylinder(radius=r, height=z1 - z0, resolution=24,
                                                       float_dtype=o3d.core.float64)
    neck = neck.translate([centre[0], centre[1], 0.5 * (z0 + z1)])
    out = None
    for part in tm.split(only_watertight=False):
        pm = o3d.t.geometry.TriangleMesh(o3d.core.Tensor(np.asarray(part.vertices, np.float64)),
                                         o3d.core.Tensor(np.asarray(part.faces, np.int64)))
        out = pm.boolean_union(neck) if out is None else out.boolean_union(pm)
    res = trimesh.Trimesh(out.vertex.positions.numpy(), out.triangle.indices.numpy(), process=True)
    trimesh.repair.fill_holes(res)
    trimesh.repair.fix_normals(res)
    if not res.is_watertight:
        raise RuntimeError("windex neck union is not watertight")
    return res


def main(src: str) -> None:
    import open3d as o3d
    import trimesh

    out_dir = Path(__file__).resolve().parent
    for name in MESHES:
        m = o3d.io.read_triangle_mesh(str(Path(src) / f"{name}.ply"))
        m = m.simplify_quadric_decimation(target_number_of_triangles=TARGET_FACES)
        m.remove_degenerate_triangles()
        m.remove_duplicated_vertices()
        m.remove_unreferenced_vertices()
        import numpy as np

        tm = trimesh.Trimesh(np.asarray(m.vertices), np.asarray(m.triangles), process=True)
        if name == "022_windex_bottle":
            tm = _add_windex_neck(tm)
        (out_dir / f"{name}.ply").write_bytes(tm.export(file_type="ply", encoding="binary"))


if __name__ == "__main__":
    main(sys.argv[1])
