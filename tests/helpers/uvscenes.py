"""Scenes with hand-made UVs (mirrored, stacked, on UDIM tiles): floors of quads with the UVs a
test chooses, and plates that occlude them at known heights."""

from __future__ import annotations

import numpy as np

from aobake.mesh import from_arrays
from tests.helpers.gltf_builder import GltfBuilder


def quad_part(x0, x1, z, up, uv_of):
    """A unit-high quad x in [x0, x1], y in [0, 1] at height z, facing +z (up) or -z, with uv_of(x, y)."""
    corners = np.array([[x0, 0, z], [x1, 0, z], [x1, 1, z], [x0, 1, z]], float)
    faces = [[0, 1, 2], [0, 2, 3]] if up else [[0, 2, 1], [0, 3, 2]]
    uv = np.array([uv_of(x, y) for x, y, _ in corners])
    return corners, np.array(faces), uv


def plate(z, half=1000.0):
    """A huge plate at height z facing down, all its UVs at one point: no UV area, not baked."""
    corners = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return corners, np.array([[0, 2, 1], [0, 3, 2]]), np.zeros((4, 2))


def assemble(parts):
    vertices, faces, uvs, offset = [], [], [], 0
    for v, f, t in parts:
        vertices.append(v)
        faces.append(f + offset)
        uvs.append(t)
        offset += len(v)
    vertices = np.concatenate(vertices)
    faces = np.concatenate(faces)
    normals = np.zeros_like(vertices)
    for f in faces:  # flat parts: every corner takes its face's normal
        n = np.cross(vertices[f[1]] - vertices[f[0]], vertices[f[2]] - vertices[f[0]])
        normals[f] = n / np.linalg.norm(n)
    return from_arrays(vertices, faces, normals, np.concatenate(uvs))


# --- texture sets: parts with a material each, written as an OBJ (usemtl) or a glTF ------------------

def square_part(x0, y0, size, uv_of=None):
    """A square size x size at z = 0 from (x0, y0), facing +z, UVs filling [0, 1]^2 (or uv_of(x, y))."""
    corners = np.array([[x0, y0, 0], [x0 + size, y0, 0], [x0 + size, y0 + size, 0], [x0, y0 + size, 0]], float)
    uv_of = uv_of or (lambda x, y: ((x - x0) / size, (y - y0) / size))
    return corners, np.array([[0, 1, 2], [0, 2, 3]]), np.array([uv_of(x, y) for x, y, _ in corners], float)


def disk_part(cx, cy, radius, height, segments=256):
    """A disk of `radius` centred over (cx, cy) at `height`, facing down (-z), all its UVs at one
    point: it occludes and is not baked."""
    a = np.linspace(0, 2 * np.pi, segments + 1)[:-1]
    v = np.vstack([[cx, cy, height], np.column_stack([cx + radius * np.cos(a), cy + radius * np.sin(a),
                                                      np.full(segments, height)])])
    f = np.array([[0, 1 + (i + 1) % segments, 1 + i] for i in range(segments)])
    return v, f, np.zeros((len(v), 2))


def disk_F(r, height, radius):
    """Cosine-weighted F of a floor point at offset r from the axis of a parallel coaxial disk
    (radius, height) above it: 1 - the differential element's view factor to the disk,
    (1 - (h^2 + r^2 - a^2) / sqrt((h^2 + r^2 + a^2)^2 - 4 r^2 a^2)) / 2."""
    h, a = height, radius
    return 1 - 0.5 * (1 - (h * h + r * r - a * a) / np.sqrt((h * h + r * r + a * a) ** 2 - 4 * r * r * a * a))


def write_material_obj(path, materials: dict) -> str:
    """An OBJ (v/vt/vn, one `usemtl` per material, in the order given) and its MTL beside it:
    materials {name: [(vertices (n, 3), faces (m, 3), uv (n, 2)), ...]}, each part flat (its
    vertices take its first face's normal)."""
    path = str(path)
    mtl = path[:-4] + ".mtl"
    lines, offset = ["mtllib " + mtl.rsplit("/", 1)[-1]], 0
    for name, parts in materials.items():
        lines.append(f"usemtl {name}")
        for v, f, uv in parts:
            n = np.cross(v[f[0, 1]] - v[f[0, 0]], v[f[0, 2]] - v[f[0, 0]])
            n = (n / np.linalg.norm(n)).tolist()
            lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in v.tolist()]
            lines += [f"vt {s!r} {t!r}" for s, t in uv.tolist()]
            lines += [f"vn {n[0]!r} {n[1]!r} {n[2]!r}"] * len(v)
            lines += ["f " + " ".join(f"{i}/{i}/{i}" for i in (tri + offset + 1).tolist()) for tri in f]
            offset += len(v)
    with open(path, "w") as out:
        out.write("\n".join(lines) + "\n")
    with open(mtl, "w") as out:
        out.write("".join(f"newmtl {name}\nKd 0.8 0.8 0.8\n\n" for name in materials))
    return path


def write_material_gltf(path, materials: dict, name: str = "sets") -> str:
    """A GLB of one mesh (and its node, both called `name`) with a primitive per material (flat
    normals, TEXCOORD_0 in glTF's convention): materials {name: [(vertices, faces, uv), ...]}
    as write_material_obj's."""
    b = GltfBuilder()
    b.doc["materials"] = [{"name": name} for name in materials]
    prims = []
    for k, parts in enumerate(materials.values()):
        v, f, uv = assemble_arrays(parts)
        normals = np.zeros_like(v)
        for tri in f:
            n = np.cross(v[tri[1]] - v[tri[0]], v[tri[2]] - v[tri[0]])
            normals[tri] = n / np.linalg.norm(n)
        gl_uv = np.column_stack([uv[:, 0], 1 - uv[:, 1]]).astype(np.float32)  # glTF's v runs down
        prims.append({"attributes": {"POSITION": b.accessor(v.astype(np.float32)),
                                     "NORMAL": b.accessor(normals.astype(np.float32)), "TEXCOORD_0": b.accessor(gl_uv)},
                      "indices": b.accessor(f.reshape(-1).astype(np.uint32), 5125), "material": k})
    b.doc["meshes"] = [{"name": name, "primitives": prims}]
    b.node(mesh=0, name=name)
    return str(b.write(path))


def assemble_arrays(parts):
    """(vertices, faces, uv) of parts laid end to end (no shared vertices)."""
    offsets = np.cumsum([0] + [len(v) for v, _, _ in parts])
    return (np.concatenate([v for v, _, _ in parts]), np.concatenate([f + o for (_, f, _), o in zip(parts, offsets)]),
            np.concatenate([uv for _, _, uv in parts]))


def baked_set_preview(tmp_path, materials: dict, settings):
    """(the OBJ, out folder, the preview's inputs) of `materials` written as pair.obj (write_material_obj)
    and baked into tmp_path / "out" with `settings`: a texture-set bake, which `aobake preview`
    reads as one row."""
    from aobake.batch import bake_folder
    from aobake.preview.sheet import read_rows

    src = write_material_obj(tmp_path / "pair.obj", materials)
    out = tmp_path / "out"
    bake_folder([src], str(out), settings)
    name, rows, kind = read_rows(str(out))
    assert (name, kind, len(rows)) == ("pair", "sets", 1)
    return src, out, rows[0].inputs
