"""The bake folder: the names and layout of its NAME_* files, written and read in one place.

Written (write_bake): NAME_ao.exr (R, G, B = B, A = F, coverage), NAME_F.png, NAME_B.png,
NAME_stderr.exr, NAME_latlong.exr, NAME_misses.png (high-to-low bakes), NAME.obj/.mtl and
NAME.glb, NAME_manifest.json last (or
NAME.glb and NAME.ply for per-vertex bakes). Read back: NAME_ao.exr as Maps, a bake as a
`BakeView` (maps, settings and, when asked, the traced mesh and texels re-derived from NAME.obj:
the OBJ holds the traced triangles with their atlas UVs, and rasterizing them at the bake's
resolution and supersampling gives the bake's texels again).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor, wait
from dataclasses import dataclass, replace

import numpy as np

from ..atlas import Atlas
from ..env.latlong import LATLONG_CHANNELS, latlong_channels, srgb
from ..errors import InputError, OutputError
from ..maps import Maps
from ..mesh import Mesh, load_meshes
from ..paths import Claim, check_name, check_outputs, inside
from ..progress import Stopwatch
from ..raster import rasterize
from ..surface import Texels
from ..tangent.maps import to_convention
from ..tangent.mikktspace import vertex_tangents
from .atomic import Transaction, file_record, transaction
from .engines import ao_channel, pack, packed_name, preset_images, read_pack_texture
from .glb import write_glb
from .gltfasset import is_gltf, referenced_files
from .gltfwrite import write_asset_glb
from .images import read_image, write_exr, write_png8, write_png16
from .manifest import (
    bake_manifest,
    read_manifest,
    sha256_file,
    vertex_manifest,
    write_manifest,
)
from .obj import write_obj
from .ply import COMMENT as PLY_COMMENT
from .ply import FACE_DTYPE as PLY_FACE
from .ply import VERTEX_DTYPE as PLY_VERTEX
from .ply import write_ply

AO_CHANNELS = ("R", "G", "B", "A", "coverage")  # coverage: 1 on charts, 0 in the gutter


def read_maps(ao_path: str, stderr_path: str) -> Maps:
    """Maps from NAME_ao.exr (R, G, B = B, A = F, coverage) and NAME_stderr.exr."""
    ao, names = read_image(ao_path)
    if tuple(names[:5]) != AO_CHANNELS:
        raise InputError(f"{ao_path}: channels {names} are not an aobake AO map ({', '.join(AO_CHANNELS)})")
    err, _ = read_image(stderr_path)
    if err.shape[:2] != ao.shape[:2]:
        raise InputError(f"{stderr_path}: size {err.shape[:2]} differs from {ao_path}'s {ao.shape[:2]}")
    return Maps(ao[..., 3].copy(), ao[..., :3].copy(), err[..., 0].copy(), ao[..., 4] > 0.5)


def write_ao_exr(path: str, maps: Maps) -> None:
    """NAME_ao.exr layout (R, G, B = B, A = F, coverage)."""
    ao = np.concatenate([maps.B, maps.F[..., None], maps.coverage[..., None]], axis=-1)
    write_exr(path, ao, AO_CHANNELS)


@dataclass(frozen=True)
class BakeView:
    """A finished bake as environment lighting needs it.

    name : str                the bake's NAME
    maps : Maps               F, B, coverage (from NAME_ao.exr or memory)
    settings : dict           the bake's settings (BakeSettings.to_dict(): weighting, seed, ...)
    mesh : Mesh or None       the traced mesh (None until needed when read from files)
    atlas : Atlas or None
    texels : Texels or None   the bake's surface points
    """

    name: str
    maps: Maps
    settings: dict
    mesh: Mesh | None = None
    atlas: Atlas | None = None
    texels: Texels | None = None

    @property
    def weighting(self) -> str:
        return self.settings.get("weighting", "cosine")


def from_result(result, name: str = "bake") -> BakeView:
    """BakeView of a pipeline.BakeResult (nothing re-read)."""
    return BakeView(name, result.maps, result.settings.to_dict(), result.mesh, result.atlas, result.texels)


def split_ao_path(path: str) -> tuple[str, str, str]:
    """(folder, NAME, prefix) of a NAME_ao.exr or NAME_gl_ao.exr path."""
    folder, base = os.path.split(os.fspath(path))
    for prefix in ("gl_", ""):
        suffix = f"_{prefix}ao.exr"
        if base.endswith(suffix) and len(base) > len(suffix):
            return folder, base[: -len(suffix)], prefix
    raise InputError(f"{path}: not a NAME_ao.exr (the name must end in _ao.exr)")


def read_bake(ao_path: str, geometry: bool = False) -> BakeView:
    """BakeView of the output folder holding `ao_path` (NAME_ao.exr).

    geometry : also load NAME.obj and re-rasterize the texels (needed by the reference only).
    Raises InputError naming the file that is missing or unusable.
    """
    folder, name, _ = split_ao_path(ao_path)
    maps = read_ao_exr(ao_path)
    manifest_path = os.path.join(folder, f"{name}_manifest.json")
    settings = {}
    if os.path.isfile(manifest_path):
        try:
            settings = read_manifest(manifest_path).get("settings", {})
        except (OSError, ValueError, RecursionError, AttributeError) as exc:
            raise InputError(f"{manifest_path}: cannot read manifest ({type(exc).__name__}: {exc})") from None
    elif geometry:
        raise InputError(f"{manifest_path}: no such file (the reference needs the bake's settings)")
    view = BakeView(name, maps, settings)
    if not geometry:
        return view
    if settings.get("sources") or settings.get("from_rule"):
        raise InputError(f"{ao_path}: a high-to-low bake: its F was traced on the source mesh, which {name}.obj "
                         "(the target) does not hold, so its texels cannot be traced again from this folder")
    mesh, atlas = read_obj_atlas(os.path.join(folder, f"{name}.obj"))

    texels = rasterize(mesh, atlas, maps.resolution, int(settings.get("supersample", 1)))
    return BakeView(name, maps, settings, mesh, atlas, texels)


def read_obj_atlas(path: str) -> tuple[Mesh, Atlas]:
    """The mesh of a bake's NAME.obj and its atlas (the OBJ's own UVs, one vertex per UV)."""
    if not os.path.isfile(path):
        raise InputError(f"{path}: no such file (the reference traces the bake's mesh)")
    mesh = load_meshes([path])
    if mesh.uv is None:
        raise InputError(f"{path}: has no texture coordinates; not an aobake NAME.obj")
    atlas = Atlas(np.arange(len(mesh.vertices)), mesh.faces, mesh.uv, "mesh")
    return mesh, atlas


def prepare_outdir(outdir: str) -> None:
    """Check that `outdir` is, or can be made, a writable folder, without making it (a failed
    run leaves no empty folder): the nearest existing ancestor must be a writable folder."""
    path = os.path.abspath(os.fspath(outdir))
    if "\x00" in path:
        raise OutputError(f"{outdir!r}: holds a NUL character")
    head = path
    while not os.path.exists(head):
        parent = os.path.dirname(head)
        if parent == head:
            break
        head = parent
    if not os.path.isdir(head):
        raise OutputError(f"{outdir}: cannot create output folder ({head} is not a folder)")
    if not os.access(head, os.W_OK | os.X_OK):
        raise OutputError(f"{outdir}: output folder is not writable" if head == path else
                          f"{outdir}: cannot create output folder ({head} is not writable)")


def write_maps(outdir: str, name: str, maps: Maps, prefix: str = "", weighting: str = "cosine",
               b_png: bool = True) -> dict:
    """NAME_ao.exr (RGB = B, A = F, coverage), NAME_F.png, NAME_B.png (unless not `b_png`),
    NAME_stderr.exr and NAME_latlong.exr (env.latlong.LATLONG_DOC: lat-long u, v of B, mip level,
    cone of F by `weighting`)."""
    stem = os.path.join(outdir, f"{name}_{prefix}")
    files = {"ao_exr": f"{stem}ao.exr", "F_png": f"{stem}F.png", "B_png": f"{stem}B.png",
             "stderr_exr": f"{stem}stderr.exr", "latlong_exr": f"{stem}latlong.exr"}
    if not b_png:
        del files["B_png"]
    in_parallel([  # compression dominates and OpenImageIO releases the GIL: one file per core
        lambda: write_ao_exr(files["ao_exr"], maps),
        lambda: write_png16(files["F_png"], maps.F),
        *([lambda: write_png16(files["B_png"], 0.5 + 0.5 * maps.B)] if b_png else []),
        lambda: write_exr(files["stderr_exr"], maps.stderr, ("Y",)),
        lambda: write_exr(files["latlong_exr"], latlong_channels(maps, weighting), LATLONG_CHANNELS),
    ])
    return files


BT_CHANNELS = ("R", "G", "B")  # NAME_Bt.exr: the unit tangent-space B


def write_tangent_maps(outdir: str, name: str, Bt: np.ndarray, convention: str, prefix: str = "") -> dict:
    """NAME_Bt.exr (float32 RGB = unit tangent-space B) and NAME_Bt.png (16-bit, 0.5 + 0.5 B).

    Bt : (R, R, 3) in the OpenGL convention (aobake.tangentmaps); 'directx' flips green in both."""
    stem = os.path.join(outdir, f"{name}_{prefix}")
    files = {"Bt_exr": f"{stem}Bt.exr", "Bt_png": f"{stem}Bt.png"}
    bt = to_convention(Bt, convention)
    in_parallel([lambda: write_exr(files["Bt_exr"], bt, BT_CHANNELS),
                 lambda: write_png16(files["Bt_png"], 0.5 + 0.5 * bt)])
    return files


def write_engine_files(outdir: str, name: str, result, texture: np.ndarray | None) -> dict:
    """The --preset's images and --pack-into's packed texture (`texture`: read_pack_texture's)."""
    settings = result.settings
    packed = None if texture is None else pack(result.maps.F, texture, ao_channel(settings.preset))
    files: dict = {}
    jobs = []
    if settings.preset != "none":
        for key, (base, pixels) in preset_images(name, settings.preset, result.maps.F, result.maps.B, result.Bt,
                                                 packed).items():
            files[f"{settings.preset}_{key}"] = os.path.join(outdir, base)
            jobs.append((files[f"{settings.preset}_{key}"], pixels))
    if packed is not None:
        files["packed_png"] = os.path.join(outdir, packed_name(name, settings.preset))
        jobs.append((files["packed_png"], packed))
    in_parallel([lambda path=path, pixels=pixels: write_png16(path, pixels) for path, pixels in jobs])
    return files


def write_misses(outdir: str, name: str, missed: np.ndarray) -> str:
    """NAME_misses.png of a high-to-low bake: 16-bit gray, the fraction of each texel's points
    whose projection ray found no source (1 = a miss, filled from its neighbours; 0 elsewhere)."""
    path = os.path.join(outdir, f"{name}_misses.png")
    write_png16(path, missed)
    return path


def in_parallel(jobs) -> None:
    """Run independent writes on a thread pool; the first error is raised after all finish.

    On an error or an interrupt the jobs not started are cancelled and the running ones are
    waited for (a second Ctrl-C does not cut that wait short), so that no thread writes a file
    after the caller has removed its temporaries.
    """
    pool = ThreadPoolExecutor(max_workers=min(len(jobs), os.cpu_count() or 1) or 1)
    futures: list = []
    try:
        for job in jobs:  # an interrupt may come between two submissions: those running are waited for
            futures.append(pool.submit(job))
        for future in futures:
            future.result()
    except BaseException:
        for future in futures:
            future.cancel()
        while True:
            try:
                wait(futures)
                break
            except KeyboardInterrupt:
                continue
        raise
    finally:
        pool.shutdown(wait=False)


def write_meshes(outdir: str, name: str, mesh: Mesh, atlas: Atlas, f_png: str, F: np.ndarray,
                 tangents: np.ndarray | None = None, glb: bool = True) -> dict:
    """NAME.obj (+ .mtl) and NAME.glb with the atlas UVs: the GLB takes NAME_F.png (linear data)
    as its occlusionTexture; the OBJ's material takes NAME_F_preview.png, F sRGB-encoded, as its
    diffuse map, because OBJ viewers (Blender among them) read map_Kd as sRGB colour: with the
    linear NAME_F.png, F = 0.5 would show as albedo 0.21.

    tangents : (F, 3, 4) MikkTSpace per atlas face corner (tangentmaps.atlas_tangents), written as
        NAME.glb's TANGENT; the GLB's vertices split where a vertex's corners have different ones.
    """
    positions = mesh.vertices[atlas.vmapping]
    normals = mesh.normals[atlas.vmapping]
    files = {"obj": os.path.join(outdir, f"{name}.obj"), "mtl": os.path.join(outdir, f"{name}.mtl"),
             "glb": os.path.join(outdir, f"{name}.glb"), "F_preview_png": os.path.join(outdir, f"{name}_F_preview.png")}
    with open(f_png, "rb") as f:
        png = f.read()
    glb_map, glb_faces, glb_tangents = np.arange(len(positions)), atlas.faces, None
    if tangents is not None:
        glb_map, glb_faces, glb_tangents = vertex_tangents(tangents, atlas.faces)
    in_parallel([
        lambda: write_png8(files["F_preview_png"], srgb(F)),
        lambda: write_obj(files["obj"], positions, normals, atlas.uv, atlas.faces,
                          texture=os.path.basename(files["F_preview_png"])),
        *([lambda: write_glb(files["glb"], positions[glb_map], normals[glb_map], glb_faces, atlas.uv[glb_map],
                             occlusion_png=png, tangents=glb_tangents)] if glb else []),
    ])
    if not glb:
        del files["glb"]
    return files


def write_asset(outdir: str, result, f_png: str) -> tuple[str, dict]:
    """NAME.glb of a glTF input baked as an asset (exchange.gltfwrite): (its path, what was added)."""
    path = os.path.join(outdir, f"{result.name}.glb")
    with open(f_png, "rb") as f:
        png = f.read()
    s = result.settings
    report = write_asset_glb(path, result.asset, result.atlas.uv, result.atlas.faces, result.atlas.source != "mesh",
                             png, tangents=s.bent_space != "object" or s.preset != "none", name=result.name)
    return path, report


def write_bake(outdir: str, result, manifest_extra: dict | None = None):
    """Write a pipeline.BakeResult as a bake folder; returns the result with `files` and `manifest`.

    Maps: NAME_ao.exr, NAME_F.png, NAME_B.png, NAME_stderr.exr, NAME_latlong.exr (and NAME_gl_*
    with method 'both'), NAME.obj/.mtl and NAME.glb with the atlas. Per-vertex bakes: NAME.glb
    (COLOR_0 = F, _BENT_NORMAL = B) and NAME.ply. NAME_manifest.json last.
    `manifest_extra` is merged into the manifest (batch builds record their build key).

    All or nothing: every file is written into a staging folder inside `outdir` and checked, and
    all are moved into place only when all are complete, the manifest (which lists each file's
    size and sha256 under 'checksums') last. A failure or an interrupt leaves the folder's
    previous complete set, or nothing (not even the folder, when this made it).
    """
    settings = result.settings
    check_name(result.name, "the output name", OutputError)
    check_inputs_kept(outdir, result.name, result.inputs)
    texture = read_pack_texture(settings.pack_into) if settings.pack_into is not None else None  # fail before writing
    prepare_outdir(outdir)
    with transaction() as tx:
        files, manifest = _write_bake_files(tx.staging(outdir), result, settings, texture, manifest_extra, tx)
    files = {k: os.path.join(outdir, os.path.basename(v)) for k, v in files.items()}
    return replace(result, files=files, manifest=manifest)


def check_inputs_kept(outdir: str, name: str, inputs) -> None:
    """OutputError when a file of the bake folder (NAME.*, NAME_*) would replace an input or a
    file an input glTF names (its .bin, its images): `aobake bake hero.glb -o .` wrote its
    NAME.glb over hero.glb itself. The inputs are only read (paths.check_outputs, which the
    commands call with all their inputs before any work)."""
    paths = [os.fspath(p) for p in inputs]
    paths += [f for p in paths if is_gltf(p) for f in referenced_files(p)]
    check_outputs(paths, claims=[Claim.bake(outdir, name)], others=False)


def _write_bake_files(outdir: str, result, settings, texture, manifest_extra, tx: Transaction):
    """Every file of the bake folder into `outdir` (the transaction's staging folder), the manifest last."""
    watch = Stopwatch()
    asset_report: dict = {}
    with watch("write"):
        if result.maps is None:
            files = write_vertex_bake(outdir, result.name, result)
        else:
            b_png = settings.bent_space != "tangent"
            files = write_maps(outdir, result.name, result.maps, weighting=settings.weighting, b_png=b_png)
            if settings.bent_space != "object":
                files.update(write_tangent_maps(outdir, result.name, result.Bt, settings.normal_convention))
            if result.gl_maps is not None:
                gl_files = write_maps(outdir, result.name, result.gl_maps, prefix="gl_",
                                      weighting=settings.weighting, b_png=b_png)
                if settings.bent_space != "object":
                    gl_files.update(write_tangent_maps(outdir, result.name, result.gl_Bt, settings.normal_convention,
                                                       prefix="gl_"))
                files.update({f"gl_{k}": v for k, v in gl_files.items()})
            files.update(write_engine_files(outdir, result.name, result, texture))
            if getattr(result, "misses", None) is not None:
                files["misses_png"] = write_misses(outdir, result.name, result.misses)
            asset = getattr(result, "asset", None)
            files.update(write_meshes(outdir, result.name, result.mesh, result.atlas, files["F_png"],
                                      result.maps.F, result.tangents, glb=asset is None))
            if asset is not None:
                files["glb"], asset_report = write_asset(outdir, result, files["F_png"])
    seconds = {**result.seconds, **watch.seconds}
    manifest = (vertex_manifest(result, seconds, files) if result.maps is None else
                bake_manifest(result, seconds, files))
    if texture is not None:
        manifest["packed_from"] = {"path": os.path.abspath(settings.pack_into),
                                   "sha256": sha256_file(settings.pack_into),
                                   "channel": "RGBA"[ao_channel(settings.preset)]}
    if result.maps is not None and getattr(result, "asset", None) is not None:
        manifest["gltf_asset"] = asset_report
    manifest.update(result.extra)
    manifest.update(manifest_extra or {})
    manifest["checksums"] = checksums(tx)
    files["manifest"] = os.path.join(outdir, f"{result.name}_manifest.json")
    tx.last(files["manifest"])
    write_manifest(files["manifest"], manifest)
    return files, manifest


def checksums(tx: Transaction) -> dict:
    """{file name: {'size', 'sha256'}} of the files `tx` wrote so far (for the manifest)."""
    return {os.path.basename(f): record for f, record in tx.records().items()}


def verify_checksums(folder: str, manifest: dict) -> str | None:
    """Why the files of a bake folder are not the ones its manifest lists, or None when they
    all are (each present, of the recorded size and sha256)."""
    records = manifest.get("checksums")
    if not isinstance(records, dict) or not records:
        return "manifest lists no checksums"
    for name, record in records.items():
        try:
            path = inside(folder, name, "manifest file entry")
        except InputError as exc:
            return str(exc)
        if not isinstance(record, dict):
            return f"checksum of {name} unreadable"
        try:
            if os.path.getsize(path) != record.get("size"):
                return f"output changed: {name} (size)"
            if file_record(path)["sha256"] != record.get("sha256"):
                return f"output changed: {name} (sha256)"
        except OSError:
            return f"output missing: {name}"
    return None


def write_vertex_bake(outdir: str, name: str, result) -> dict:
    """NAME.glb (COLOR_0 = F, _BENT_NORMAL = B) and NAME.ply of a per-vertex bake."""
    mesh = result.mesh
    files = {"glb": os.path.join(outdir, f"{name}.glb"), "ply": os.path.join(outdir, f"{name}.ply")}
    color = np.repeat(result.vertex_F[:, None], 3, axis=1)
    write_glb(files["glb"], mesh.vertices, mesh.normals, mesh.faces,
              attributes={"COLOR_0": color, "_BENT_NORMAL": result.vertex_B})
    write_ply(files["ply"], mesh.vertices, mesh.normals, mesh.faces, result.vertex_F, result.vertex_B)
    return files


def read_ao_exr(path) -> Maps:
    """Read a NAME_ao.exr (R, G, B = bent normal, A = F, coverage) into Maps.

    The stderr of the returned Maps is zero (it lives in NAME_stderr.exr, not needed here).
    Raises InputError naming the file when it is missing, unreadable, not square, lacks a
    channel or holds non-finite values on covered texels.
    """
    pixels, names = read_image(path)
    missing = [c for c in AO_CHANNELS if c not in names]
    if missing:
        raise InputError(f"{path}: not an aobake NAME_ao.exr: channels are ({', '.join(names)}), "
                         f"missing {', '.join(missing)} (expected {', '.join(AO_CHANNELS)})")
    h, w = pixels.shape[:2]
    if h != w:
        raise InputError(f"{path}: maps are square, this image is {w} x {h}")
    channel = {c: pixels[..., names.index(c)] for c in AO_CHANNELS}
    coverage = channel["coverage"] > 0.5
    F = channel["A"].astype(np.float32)
    B = np.stack([channel["R"], channel["G"], channel["B"]], axis=-1).astype(np.float32)
    bad = coverage & ~(np.isfinite(F) & np.isfinite(B).all(axis=-1))
    if bad.any():
        raise InputError(f"{path}: {int(bad.sum())} covered texels hold NaN or infinite values")
    return Maps(F, B, np.zeros_like(F), coverage)


def read_vertex_bake(path: str) -> tuple[Mesh, np.ndarray, np.ndarray]:
    """(mesh, F (V,), B (V, 3)) of a per-vertex bake's NAME.ply (exchange.ply.write_ply's layout)."""
    if not os.path.isfile(path):
        raise InputError(f"{path}: no such file (a per-vertex bake writes NAME.ply)")
    with open(path, "rb") as f:
        data = f.read()
    end = data.find(b"end_header\n")
    header = data[:end].decode("ascii", "replace").splitlines() if end > 0 else []
    counts = {line.split()[1]: int(line.split()[2]) for line in header if line.startswith("element ")}
    if PLY_COMMENT not in header or set(counts) != {"vertex", "face"}:
        raise InputError(f"{path}: not a per-vertex bake written by aobake (PLY with ao and bent_* properties)")
    body = end + len(b"end_header\n")
    nv, nf = counts["vertex"], counts["face"]
    if len(data) != body + nv * PLY_VERTEX.itemsize + nf * PLY_FACE.itemsize:
        raise InputError(f"{path}: truncated or not aobake's binary layout")
    v = np.frombuffer(data, PLY_VERTEX, nv, body)
    faces = np.frombuffer(data, PLY_FACE, nf, body + nv * PLY_VERTEX.itemsize)["i"].astype(np.int64)
    mesh = Mesh(v["p"].astype(np.float64), faces, v["n"].astype(np.float64), None, (path,))
    return mesh, v["ao"].astype(np.float64), v["b"].astype(np.float64)
