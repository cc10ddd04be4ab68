"""Compare aobake.tangent.mikktspace with Blender's MikkTSpace (Mesh.calc_tangents) on real meshes.

Blender is used as a Python module in a venv of its own, never a dependency of aobake:

    python3 -m venv BPY_VENV && BPY_VENV/bin/pip install bpy    # Python 3.11

    .venv/bin/python -m scripts.dev.check_mikktspace_blender [--bpy-python BPY_VENV/bin/python]
        [--meshes spot,bunny,...] [--fixture tests/data/mikktspace_blender.npz]

(--bpy-python defaults to $AOBAKE_BPY_PYTHON.) Run from the repository root as a module, so the
tree it sits in is the aobake it checks; the bpy side imports only numpy and bpy, since it runs
this file by path under Blender's interpreter.

The script runs itself under the bpy interpreter (--blender-worker IN OUT) to build each mesh
with the bpy data API (vertex order and loop order kept; no importer, so no axis swap and no UV
flip), set its UVs and custom split normals, run calc_tangents() and read back per loop: the
tangent, bitangent_sign and the corner normals Blender actually used.

Normals, so the comparison is fair: MikkTSpace uses whatever normals it is given, Blender its
own corner normals. We give Blender aobake's shading normals as custom split normals; Blender
stores those compressed (two shorts in a per-fan frame), so what it uses differs from ours by
up to ~1e-4 rad. Two comparisons are reported:
  same-normals : ours run on Blender's own corner data read back (positions, the corner normals
                 Blender used, its UVs), unindexed: identical input, so this measures the two
                 implementations alone.
  aobake-input : ours run as the pipeline will (the atlas's indexed vertices and aobake's own
                 unquantised normals): adds the effect of Blender's normal compression.
Meshes without file UVs get an xatlas atlas (aobake.unwrap.xatlas_atlas).

Texel frames: a coarse smooth torus is baked by Cycles (NORMAL, tangent space, 256², 1 sample)
with a material whose shading normal is normalize(N + offset); at every pixel centre inside a
UV triangle, object_to_tangent(that normal, texel_frames(...)) is compared with Blender's
pixel, for our default (MikkTSpace) frames and for three other conventions (Gram–Schmidt
orthonormalised, unit interpolated normal, transpose instead of inverse), to show which one
Blender's baker uses.

--fixture writes a small reference for tests/exchange/test_tangents.py: Blender's result on a subset of
spot.obj (file UVs with seams and mirrored faces), on a procedural mesh with edge cases
(mirrored UVs, zero-area UV triangles, a degenerate triangle, a non-manifold edge, a vertex
duplicated at another's position) and 1500 pixels of the torus bake, so the tests compare
against Blender without bpy installed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
MESHES = ROOT.parent / "shared" / "assets" / "meshes"
DEFAULT_BPY = os.environ.get("AOBAKE_BPY_PYTHON", "")
NAMES = {"spot": "spot.obj", "bunny": "stanford-bunny.obj", "fandisk": "fandisk.obj", "teapot": "teapot.obj"}


# ---------------------------------------------------------------- the bpy side (no aobake)

BAKE_SIZE = 256
BAKE_OFFSET = tuple(0.4 * np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0))  # bake material normal: normalize(N + offset)
# (|offset| = 0.4 keeps the shading normal within 24° of N: Cycles bends normals far from N)


def blender_worker(src: str, dst: str) -> None:
    """Build each mesh in bpy, calc_tangents(), write Blender's per-loop results; for a mesh
    marked bake, also bake its tangent-space normal map with Cycles."""
    import bpy

    data = np.load(src)
    names = json.loads(str(data["names"]))
    out = {"blender_version": np.array(bpy.app.version_string)}
    for name in names:
        pos = data[f"{name}/positions"].astype(np.float32)
        faces = data[f"{name}/faces"].astype(np.int32)
        uv = data[f"{name}/loop_uv"].astype(np.float32)
        nrm = data[f"{name}/loop_normals"].astype(np.float32) if f"{name}/loop_normals" in data else None
        n_loops = faces.size
        me = bpy.data.meshes.new(name)
        me.vertices.add(len(pos))
        me.vertices.foreach_set("co", pos.ravel())
        me.loops.add(n_loops)
        me.loops.foreach_set("vertex_index", faces.ravel())
        me.polygons.add(len(faces))
        me.polygons.foreach_set("loop_start", np.arange(0, n_loops, 3, dtype=np.int32))
        me.update(calc_edges=True)
        layer = me.uv_layers.new(name="UVMap")
        layer.uv.foreach_set("vector", uv.ravel())
        if nrm is None:
            me.shade_smooth()  # Blender's own per-vertex normals
        else:
            me.normals_split_custom_set([tuple(n) for n in nrm])
        if f"{name}/bake" in data:
            out[f"{name}/pixels"] = _bake_tangent_normals(bpy, me)
        me.calc_tangents(uvmap="UVMap")
        got_v = np.empty(n_loops, np.int32)
        me.loops.foreach_get("vertex_index", got_v)
        assert (got_v == faces.ravel()).all(), "Blender reordered loops"
        tangent = np.empty(n_loops * 3, np.float32)
        me.loops.foreach_get("tangent", tangent)
        sign = np.empty(n_loops, np.float32)
        me.loops.foreach_get("bitangent_sign", sign)
        normals = np.empty(n_loops * 3, np.float32)
        me.corner_normals.foreach_get("vector", normals)
        uv_back = np.empty(n_loops * 2, np.float32)  # (the layer's old Python handle is stale now)
        me.uv_layers["UVMap"].uv.foreach_get("vector", uv_back)
        co = np.empty(len(pos) * 3, np.float32)
        me.vertices.foreach_get("co", co)
        out[f"{name}/tangent"] = np.concatenate([tangent.reshape(-1, 3), sign[:, None]], axis=1)
        out[f"{name}/corner_normals"] = normals.reshape(-1, 3)
        out[f"{name}/loop_uv"] = uv_back.reshape(-1, 2)
        out[f"{name}/positions"] = co.reshape(-1, 3)
    np.savez(dst, **out)


def _bake_tangent_normals(bpy, me) -> np.ndarray:
    """Cycles NORMAL bake in tangent space of a material whose shading normal is
    normalize(N + offset): (H, W, 3) float32, 0.5 + 0.5 n, row 0 at v = 0 (Blender's order)."""
    scene = bpy.context.scene
    for other in list(bpy.data.objects):
        bpy.data.objects.remove(other)
    ob = bpy.data.objects.new(me.name, me)
    scene.collection.objects.link(ob)
    bpy.context.view_layer.objects.active = ob
    ob.select_set(True)
    image = bpy.data.images.new("bake", BAKE_SIZE, BAKE_SIZE, float_buffer=True)
    mat = bpy.data.materials.new("bake")
    if bpy.app.version < (5, 0, 0):
        mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = next(n for n in nodes if n.type == "BSDF_PRINCIPLED")
    geometry = nodes.new("ShaderNodeNewGeometry")
    add = nodes.new("ShaderNodeVectorMath")
    add.operation = "ADD"
    add.inputs[1].default_value = BAKE_OFFSET
    unit = nodes.new("ShaderNodeVectorMath")
    unit.operation = "NORMALIZE"
    links.new(geometry.outputs["Normal"], add.inputs[0])
    links.new(add.outputs[0], unit.inputs[0])
    links.new(unit.outputs[0], bsdf.inputs["Normal"])
    target = nodes.new("ShaderNodeTexImage")
    target.image = image
    nodes.active = target
    me.materials.append(mat)
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 1
    bpy.ops.object.bake(type="NORMAL", normal_space="TANGENT", margin=0, use_clear=True)
    return np.array(image.pixels[:], np.float32).reshape(BAKE_SIZE, BAKE_SIZE, 4)[..., :3]


# ---------------------------------------------------------------- the aobake side

def run_blender(meshes: dict, bpy_python: str, bake=()) -> dict:
    """meshes: name -> (positions (V,3), faces (F,3), loop_uv (3F,2), loop_normals (3F,3) or None:
    Blender's own smooth normals)."""
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.npz")
        arrays = {"names": np.array(json.dumps(list(meshes)))}
        for name, (pos, faces, uv, nrm) in meshes.items():
            arrays.update({f"{name}/positions": pos, f"{name}/faces": faces, f"{name}/loop_uv": uv})
            if nrm is not None:
                arrays[f"{name}/loop_normals"] = nrm
            if name in bake:
                arrays[f"{name}/bake"] = np.array(True)
        np.savez(src, **arrays)
        subprocess.run([bpy_python, __file__, "--blender-worker", src, dst], check=True,
                       stdout=subprocess.DEVNULL)
        with np.load(dst) as d:
            return {k: d[k] for k in d.files}


def angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-30)
    b = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-30)
    return np.degrees(np.arccos(np.clip(np.einsum("nd,nd->n", a, b), -1, 1)))


def agreement(ours: np.ndarray, blender: np.ndarray) -> dict:
    """ours, blender: (L, 4) per loop."""
    ang = angles_deg(ours[:, :3].astype(np.float64), blender[:, :3].astype(np.float64))
    return {"median_deg": float(np.median(ang)), "p99_deg": float(np.percentile(ang, 99)),
            "max_deg": float(ang.max()), "over_1deg": int((ang > 1).sum()),
            "sign_agree_pct": float(100 * np.mean(ours[:, 3] == blender[:, 3])),
            "max_abs_diff": float(np.abs(ours[:, :3] - blender[:, :3]).max())}


def load_case(name: str, folder: Path = MESHES):
    """(label, Mesh, atlas (vmapping, faces, uv)) for a shared mesh."""
    from aobake.exchange.meshfile import read_mesh
    from aobake.unwrap import xatlas_atlas

    mesh = read_mesh([str(folder / NAMES[name])])
    if mesh.uv is not None:
        return f"{name} (file UVs)", mesh, (np.arange(len(mesh.vertices)), mesh.faces, mesh.uv)
    atlas = xatlas_atlas(mesh, 1024)
    assert (atlas.vmapping[atlas.faces] == mesh.faces).all()
    return f"{name} (xatlas)", mesh, (atlas.vmapping, atlas.faces, atlas.uv)


def blender_input(mesh, atlas):
    vmap, afaces, auv = atlas
    return (mesh.vertices.astype(np.float32), mesh.faces.astype(np.int32),
            auv[afaces].reshape(-1, 2).astype(np.float32),
            mesh.normals[mesh.faces].reshape(-1, 3).astype(np.float32))


def unindexed(res: dict, name: str, faces: np.ndarray):
    """Blender's own per-corner data as an unindexed mesh for mikktspace."""
    pos = res[f"{name}/positions"][faces].reshape(-1, 3)
    corners = np.arange(faces.size).reshape(-1, 3)
    return pos, res[f"{name}/corner_normals"], res[f"{name}/loop_uv"], corners


def grid_faces(idx: np.ndarray) -> np.ndarray:
    """(2 nx ny, 3) triangles of a grid of vertex indices idx (nx + 1, ny + 1), two per cell."""
    a, b = idx[:-1, :-1].reshape(-1), idx[1:, :-1].reshape(-1)
    c, d = idx[1:, 1:].reshape(-1), idx[:-1, 1:].reshape(-1)
    return np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1).reshape(-1, 3)


def edge_case_mesh():
    """A small procedural mesh with mikktspace's edge cases, per-loop data for Blender.

    A 6 x 4 grid on a bent sheet, UVs u = |x| (the left half mirrored: w = -1), except that the
    column left of x = 0 takes the u of x = 0, so the strip of cells between them has zero UV
    area: "group with any" triangles that join whichever group reaches them first, between
    mirrored and unmirrored groups (mikktspace's one order dependence). Also: a triangle whose
    corners have their own collapsed UVs (no neighbours: the default tangent), a degenerate
    triangle (two corners at one position, distinct vertices), a fin triangle on an interior
    edge (non-manifold), and a vertex duplicated at another's position. Normals: Blender's
    own smooth (per-vertex) normals, so the degenerate triangle's corners weld with their
    neighbours' and copy their tangent spaces (loop_normals None: no custom normals).
    """
    nx, ny = 6, 4
    xs, ys = np.linspace(-1, 1, nx + 1), np.linspace(0, 1, ny + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pos = np.stack([gx, gy, 0.3 * gx ** 2 + 0.1 * gy ** 2], -1).reshape(-1, 3)
    u = np.abs(gx)
    u[2] = u[3]  # zero-area strip between columns 2 and 3
    uv = np.stack([u, gy], -1).reshape(-1, 2) * 0.5 + 0.25
    idx = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
    faces = grid_faces(idx)
    loop_uv = uv[faces].copy()
    loop_uv[5, 1:] = [0.9, 0.1]  # its own UVs, two corners at one uv: zero area, no neighbours
    n = len(pos)
    dup, fin_tip = n, n + 1
    pos = np.vstack([pos, pos[idx[3, 2]], pos[idx[4, 2]] + [0.0, 0.0, 0.4]])
    faces[19] = np.where(faces[19] == idx[3, 2], dup, faces[19])  # cell (2, 1): another index
    extra = np.array([[idx[3, 1], idx[4, 2], fin_tip],  # fin on the interior edge (3,1)-(4,2)
                      [idx[3, 2], dup, idx[4, 2]]])  # degenerate: dup sits on (3, 2)
    faces = np.vstack([faces, extra])
    ext_uv = np.array([uv[idx[3, 1]], uv[idx[4, 2]], [0.95, 0.95],
                       uv[idx[3, 2]], uv[idx[3, 2]], uv[idx[4, 2]]])
    loop_uv = np.concatenate([loop_uv.reshape(-1, 2), ext_uv])
    return pos.astype(np.float32), faces.astype(np.int32), loop_uv.astype(np.float32), None


def torus(n_around: int = 10, n_tube: int = 6, radius: float = 1.0, tube: float = 0.4):
    """A coarse smooth torus (its vertex normals turn ~36-60° across a face: T and N skew a lot
    after interpolation), UVs u, v along the two angles, seams welded in 3D (positions shared,
    UVs per loop). For Blender: positions (V,3), faces (F,3), loop_uv (3F,2), None (its own
    smooth normals)."""
    ia, ib = np.meshgrid(np.arange(n_around + 1), np.arange(n_tube + 1), indexing="ij")
    phi, psi = 2 * np.pi * ia / n_around, 2 * np.pi * ib / n_tube
    ring = radius + tube * np.cos(psi)
    pos = np.stack([ring * np.cos(phi), ring * np.sin(phi), tube * np.sin(psi)], -1).reshape(-1, 3)
    uv = np.stack([ia / n_around, ib / n_tube], -1).reshape(-1, 2) * 0.9 + 0.05
    idx = np.arange(len(pos)).reshape(n_around + 1, n_tube + 1)
    faces = grid_faces(idx)
    # the seam columns repeat positions: one vertex per position, as a modelling tool keeps it
    wrap = idx.copy()
    wrap[-1, :], wrap[:, -1] = wrap[0, :], wrap[:, 0]
    wrap[-1, -1] = idx[0, 0]
    used, welded = np.unique(wrap.reshape(-1)[faces], return_inverse=True)
    return (pos[used].astype(np.float32), welded.reshape(-1, 3).astype(np.int32),
            uv[faces].reshape(-1, 2).astype(np.float32), None)


def pixel_barycentrics(loop_uv: np.ndarray, size: int, inset: float = 1e-3):
    """Pixels whose centre lies inside a UV triangle (by more than `inset` in barycentrics):
    (m,) flat pixel index (row 0 at v = 0, Blender's image order), (m,) face, (m, 3) bary."""
    tri = loop_uv.reshape(-1, 3, 2).astype(np.float64)
    ys, xs = np.mgrid[0:size, 0:size]
    centre = np.stack([(xs.ravel() + 0.5) / size, (ys.ravel() + 0.5) / size], 1)
    face = np.full(len(centre), -1)
    bary = np.zeros((len(centre), 3))
    for f, (a, b, c) in enumerate(tri):
        l12 = np.linalg.solve(np.array([b - a, c - a]).T, (centre - a).T).T
        bc = np.column_stack([1 - l12.sum(1), l12])
        inside = bc.min(1) > inset
        face[inside], bary[inside] = f, bc[inside]
    pixel = np.flatnonzero(face >= 0)
    return pixel, face[pixel], bary[pixel]


def bake_comparison(res: dict, name: str, faces: np.ndarray) -> tuple[dict, dict]:
    """Blender's tangent-space normal bake against object_to_tangent under four conventions."""
    from aobake.tangent.bent import TangentFrames, object_to_tangent, texel_frames
    from aobake.tangent.mikktspace import mikktspace

    pos, normals, loop_uv, corners = unindexed(res, name, faces)
    tangents = mikktspace(pos, normals, loop_uv, corners)
    pixel, face, bary = pixel_barycentrics(loop_uv, BAKE_SIZE)
    blender = 2 * res[f"{name}/pixels"].reshape(-1, 3)[pixel].astype(np.float64) - 1
    corner_normals = normals.reshape(-1, 3, 3)
    frames = texel_frames(tangents, corner_normals, face, bary)
    unit_n = frames.normal / np.linalg.norm(frames.normal, axis=1, keepdims=True)
    shading = unit_n + np.array(BAKE_OFFSET)  # the material's normal (Cycles' Geometry Normal is unit)
    shading /= np.linalg.norm(shading, axis=1, keepdims=True)
    m = np.stack([frames.tangent, frames.bitangent, frames.normal], axis=2)
    variants = {
        "mikktspace (default)": object_to_tangent(shading, frames),
        "orthonormalize=True": object_to_tangent(shading, texel_frames(tangents, corner_normals, face, bary,
                                                                       orthonormalize=True)),
        "unit N, unnormalised T": object_to_tangent(shading, TangentFrames(
            frames.tangent, frames.sign[:, None] * np.cross(unit_n, frames.tangent), unit_n, frames.sign)),
        "transpose of [T B N]": np.einsum("nji,nj->ni", m, shading),
    }
    rows: dict = {}
    for label, ours in variants.items():
        ang = angles_deg(ours, blender)
        rows[label] = {"median_deg": float(np.median(ang)), "p99_deg": float(np.percentile(ang, 99)),
                       "max_deg": float(ang.max())}
    rows["pixels"] = int(len(pixel))
    sample = np.sort(np.random.default_rng(0).choice(len(pixel), 1500, replace=False))
    fixture = {f"{name}/positions": pos, f"{name}/normals": normals, f"{name}/uv": loop_uv,
               f"{name}/pixel": pixel[sample].astype(np.int32),
               f"{name}/baked": res[f"{name}/pixels"].reshape(-1, 3)[pixel[sample]],
               f"{name}/bake_size": np.array(BAKE_SIZE), f"{name}/bake_offset": np.array(BAKE_OFFSET)}
    return rows, fixture


def spot_subset(mesh, max_faces: int = 1400):
    """Faces of spot.obj nearest to a point on a UV seam with mirrored faces nearby."""
    t = mesh.uv[mesh.faces]
    d1, d2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    mirrored = np.flatnonzero(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0] < 0)
    centroids = mesh.vertices[mesh.faces].mean(1)
    seed = centroids[mirrored[0]]
    keep = np.sort(np.argsort(np.linalg.norm(centroids - seed, axis=1))[:max_faces])
    used, local = np.unique(mesh.faces[keep], return_inverse=True)
    faces = local.reshape(-1, 3)
    return (mesh.vertices[used].astype(np.float32), faces.astype(np.int32),
            mesh.uv[mesh.faces[keep]].reshape(-1, 2).astype(np.float32),
            mesh.normals[mesh.faces[keep]].reshape(-1, 3).astype(np.float32))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bpy-python", default=DEFAULT_BPY)
    ap.add_argument("--meshes", default="spot,teapot,fandisk,bunny")
    ap.add_argument("--meshes-dir", type=Path, default=MESHES, help="the shared meshes (default: %(default)s)")
    ap.add_argument("--fixture", help="write the test reference (.npz) here")
    ap.add_argument("--blender-worker", nargs=2, metavar=("IN", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.blender_worker:
        blender_worker(*args.blender_worker)
        return 0

    if not args.bpy_python:
        sys.exit("no Python with bpy: pass --bpy-python or set AOBAKE_BPY_PYTHON")
    from aobake.tangent.mikktspace import mikktspace

    cases, inputs = {}, {}
    for name in [n for n in args.meshes.split(",") if n]:
        label, mesh, atlas = load_case(name, args.meshes_dir)
        cases[name] = (label, mesh, atlas)
        inputs[name] = blender_input(mesh, atlas)
    if args.fixture:
        _, spot, _ = cases["spot"] if "spot" in cases else load_case("spot", args.meshes_dir)
        inputs["spot_subset"] = spot_subset(spot)
        inputs["edge_cases"] = edge_case_mesh()
    inputs["torus_bake"] = torus()
    res = run_blender(inputs, args.bpy_python, bake=("torus_bake",))
    print(f"Blender {res['blender_version']} Mesh.calc_tangents() vs aobake.tangent.mikktspace")
    fixture = {"blender_version": res["blender_version"]}
    for name, (_pos, faces, _uv, nrm) in inputs.items():
        blender = res[f"{name}/tangent"]
        p, n, t, f = unindexed(res, name, faces)
        t0 = time.perf_counter()
        same = mikktspace(p, n, t, f).reshape(-1, 4)
        dt_same = time.perf_counter() - t0
        row = {"faces": len(faces), "same-normals": agreement(same, blender),
               "same-normals_s": round(dt_same, 3)}
        if nrm is not None:
            quant = angles_deg(nrm.astype(np.float64), res[f"{name}/corner_normals"].astype(np.float64))
            row["blender_normal_compression_deg"] = {"median": float(np.median(quant)), "max": float(quant.max())}
        if name in cases:
            label, mesh, (vmap, afaces, auv) = cases[name]
            t0 = time.perf_counter()
            ours = mikktspace(mesh.vertices[vmap], mesh.normals[vmap], auv, afaces).reshape(-1, 4)
            row["aobake-input_s"] = round(time.perf_counter() - t0, 3)
            row["aobake-input"] = agreement(ours, blender)
            row["mesh"] = label
        if name == "torus_bake":
            row["tangent-space bake, ours vs Blender's (angle)"], bake_fixture = bake_comparison(res, name, faces)
            fixture.update(bake_fixture)
        print(json.dumps({name: row}, indent=1))
        if args.fixture and name in ("spot_subset", "edge_cases"):
            fixture.update({f"{name}/positions": p.astype(np.float32), f"{name}/normals": n,
                            f"{name}/uv": t, f"{name}/blender_tangent": blender})
    if args.fixture:
        np.savez_compressed(args.fixture, **fixture)
        print(f"wrote {args.fixture}: {os.path.getsize(args.fixture) / 1024:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
