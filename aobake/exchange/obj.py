"""NAME.obj (+ NAME.mtl): the baked mesh with its atlas UVs, for re-bakes and OBJ viewers."""

from __future__ import annotations

import io
import os

import numpy as np

from .atomic import write_text


def write_obj(path: str, positions: np.ndarray, normals: np.ndarray, uv: np.ndarray,
              faces: np.ndarray, texture: str | None = None) -> None:
    """OBJ with v/vt/vn; uv in the OBJ convention (v = 0 is the image's bottom row).

    With `texture` (an sRGB-encoded picture: viewers decode map_Kd as colour), a sibling .mtl
    maps it as the diffuse colour so viewers show the bake.
    """
    out = io.StringIO()
    out.write("# written by aobake\n")
    if texture:
        mtl = os.path.splitext(path)[0] + ".mtl"
        write_text(mtl, f"# written by aobake\nnewmtl aobake\nKd 1 1 1\nKa 1 1 1\nmap_Kd {texture}\n")
        out.write(f"mtllib {os.path.basename(mtl)}\nusemtl aobake\n")
    # 17 digits: float64 read back bit for bit, so that `aobake bake NAME.obj --uv keep` lands on the
    # same texels (and a mesh far from its origin keeps its shape: 9 digits of 1e9 + x lose x)
    out.write(_rows("v %.17g %.17g %.17g\n", positions))
    out.write(_rows("vt %.17g %.17g\n", uv))
    out.write(_rows("vn %.6g %.6g %.6g\n", normals))
    out.write(_rows("f %d/%d/%d %d/%d/%d %d/%d/%d\n", np.repeat(faces + 1, 3, axis=1)))
    write_text(path, out.getvalue())


def _rows(fmt: str, values: np.ndarray) -> str:
    """One formatted line per row: a single %-format of the whole array (np.savetxt loops in Python)."""
    return (fmt * len(values)) % tuple(values.ravel().tolist())
