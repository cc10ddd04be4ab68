"""NAME.ply of a per-vertex bake: binary, with per-vertex `ao` (F) and `bent_x/y/z` (B)."""

from __future__ import annotations

import numpy as np

from .atomic import write_bytes

VERTEX_DTYPE = np.dtype([("p", "<f4", 3), ("n", "<f4", 3), ("c", "u1", 3), ("ao", "<f4"), ("b", "<f4", 3)])
FACE_DTYPE = np.dtype([("k", "u1"), ("i", "<i4", 3)])
COMMENT = "comment written by aobake: ao = F, bent_* = B"


def write_ply(path: str, vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray,
              F: np.ndarray, B: np.ndarray) -> None:
    """Binary PLY: position, normal, gray vertex colour = F (uchar), and float properties
    `ao` (F) and `bent_x`, `bent_y`, `bent_z` (B, object space)."""
    n = len(vertices)
    header = (f"ply\nformat binary_little_endian 1.0\n{COMMENT}\n"
              f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
              "property float nx\nproperty float ny\nproperty float nz\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\n"
              "property float ao\nproperty float bent_x\nproperty float bent_y\nproperty float bent_z\n"
              f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    gray = np.round(np.clip(F, 0, 1) * 255).astype(np.uint8)
    v = np.empty(n, dtype=VERTEX_DTYPE)
    v["p"], v["n"], v["c"], v["ao"], v["b"] = vertices, normals, np.repeat(gray[:, None], 3, 1), F, B
    f = np.empty(len(faces), dtype=FACE_DTYPE)
    f["k"], f["i"] = 3, faces
    write_bytes(path, header.encode("ascii") + v.tobytes() + f.tobytes())


def tristrip_faces(raw: dict | None) -> np.ndarray | None:
    """(F, 3) int64 triangles of a PLY's `tristrips` element (Stanford's igea.ply and others
    store their surface so), or None when there is none.

    raw : trimesh's `_ply_raw` metadata (element name -> {'data': {property: array}}).
    Each strip is a run of vertex indices, -1 restarting it; triangle i of a run is
    (s[i], s[i+1], s[i+2]), its first two corners swapped when i is odd so that every triangle
    keeps the strip's winding. Triangles on a repeated index are the strip's stitches, not
    surface, and are left out.
    """
    element = (raw or {}).get("tristrips")
    if not element:
        return None
    data = element.get("data", {})
    lists = data.get("vertex_indices", data.get("vertex_index"))
    if lists is None:
        return None
    indices = np.concatenate([np.asarray(s, np.int64).reshape(-1) for s in lists] or [np.zeros(0, np.int64)])
    runs = np.split(indices, np.flatnonzero(indices < 0))
    tris = []
    for run in runs:
        run = run[run >= 0]
        t = np.arange(max(len(run) - 2, 0))
        odd = t % 2 == 1
        tris.append(np.stack([np.where(odd, run[t + 1], run[t]), np.where(odd, run[t], run[t + 1]), run[t + 2]], 1))
    faces = np.concatenate(tris).astype(np.int64) if tris else np.zeros((0, 3), np.int64)
    stitch = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    return faces[~stitch]


PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
             "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
             "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def read_polygon_ply(path: str):
    """(vertices (V, 3) float64, faces (F, 3) int64 fan-triangulated, normals or None, None) of a
    binary PLY whose faces mix polygon sizes (triangles and quads), which trimesh rejects ("PLY is
    unexpected length"); None for any other PLY (trimesh reads those). ValueError on bad bytes."""
    with open(path, "rb") as f:
        data = f.read()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply") or end < 0:
        return None
    lines = data[:end].decode("latin-1").splitlines()
    fmt = next((ln.split()[1] for ln in lines if ln.startswith("format ")), "ascii")
    if fmt not in ("binary_little_endian", "binary_big_endian"):
        return None
    order = "<" if fmt == "binary_little_endian" else ">"
    elements: list = []  # [name, count, [(name, dtype) or (name, count dtype, item dtype)]]
    for ln in lines:
        w = ln.split()
        if w[:1] == ["element"]:
            elements.append([w[1], int(w[2]), []])
        elif w[:1] == ["property"] and elements:
            elements[-1][2].append((w[4], order + PLY_TYPES[w[2]], order + PLY_TYPES[w[3]]) if w[1] == "list"
                                   else (w[2], order + PLY_TYPES[w[1]]))
    if [e[0] for e in elements[:2]] != ["vertex", "face"] or any(len(p) == 3 for p in elements[0][2]):
        return None
    pos = end + len(b"end_header\n")
    vdtype = np.dtype([(p[0], p[1]) for p in elements[0][2]])
    vertex = np.frombuffer(data, vdtype, elements[0][1], pos)
    pos += vdtype.itemsize * elements[0][1]
    polygons, sizes = [], set()
    for _ in range(elements[1][1]):
        for prop in elements[1][2]:
            if len(prop) == 3:
                n = int(np.frombuffer(data, prop[1], 1, pos)[0])
                pos += np.dtype(prop[1]).itemsize
                if prop[0] in ("vertex_indices", "vertex_index"):
                    polygons.append(np.frombuffer(data, prop[2], n, pos).astype(np.int64))
                    sizes.add(n)
                pos += np.dtype(prop[2]).itemsize * n
            else:
                pos += np.dtype(prop[1]).itemsize
    if len(sizes) < 2 or min(sizes) < 3:
        return None
    faces = np.array([(p[0], p[i], p[i + 1]) for p in polygons for i in range(1, len(p) - 1)], dtype=np.int64)
    vertices = np.column_stack([vertex[a] for a in ("x", "y", "z")]).astype(np.float64)
    names = vertex.dtype.names or ()
    normals = (np.column_stack([vertex[a] for a in ("nx", "ny", "nz")]).astype(np.float64)
               if {"nx", "ny", "nz"} <= set(names) else None)
    return vertices, faces, normals, None
