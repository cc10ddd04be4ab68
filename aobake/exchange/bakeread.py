"""A bake folder read back: NAME_ao.exr as Maps, a bake as a `BakeView` (maps, settings and,
when asked, the traced mesh and texels re-derived from NAME.obj: the OBJ holds the traced
triangles with their atlas UVs, and rasterizing them at the bake's resolution and supersampling
gives the bake's texels again), a per-vertex bake's NAME.ply, and the manifest's checksums
checked against the files. exchange.bakedir writes the layout read here.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..atlas import Atlas
from ..errors import InputError
from ..maps import Maps
from ..mesh import Mesh
from ..paths import inside
from ..raster import rasterize, udim_tiles
from ..surface import Texels
from .atomic import file_record
from .bakedir import AO_CHANNELS
from .images import read_image
from .manifest import read_manifest
from .mapfiles import tile_path
from .meshfile import read_mesh
from .objasset import DEFAULT_MATERIAL, face_materials
from .ply import COMMENT as PLY_COMMENT
from .ply import FACE_DTYPE as PLY_FACE
from .ply import VERTEX_DTYPE as PLY_VERTEX


def read_maps(ao_path: str, stderr_path: str) -> Maps:
    """Maps from NAME_ao.exr (R, G, B = B, A = F, coverage) and NAME_stderr.exr."""
    ao, names = read_image(ao_path)
    if tuple(names[:5]) != AO_CHANNELS:
        raise InputError(f"{ao_path}: channels {names} are not an aobake AO map ({', '.join(AO_CHANNELS)})")
    err, _ = read_image(stderr_path)
    if err.shape[:2] != ao.shape[:2]:
        raise InputError(f"{stderr_path}: size {err.shape[:2]} differs from {ao_path}'s {ao.shape[:2]}")
    return Maps(ao[..., 3].copy(), ao[..., :3].copy(), err[..., 0].copy(), ao[..., 4] > 0.5)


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
    """BakeView of a pipeline.TextureBake (nothing re-read)."""
    return BakeView(name, result.maps, result.settings.to_dict(), result.mesh, result.atlas, result.texels)


def split_ao_path(path: str) -> tuple[str, str, str]:
    """(folder, NAME, prefix) of a NAME_ao.exr or NAME_gl_ao.exr path."""
    folder, base = os.path.split(os.fspath(path))
    for prefix in ("gl_", ""):
        suffix = f"_{prefix}ao.exr"
        if base.endswith(suffix) and len(base) > len(suffix):
            return folder, base[: -len(suffix)], prefix
    raise InputError(f"{path}: not a NAME_ao.exr (the name must end in _ao.exr)")


UDIM_TOKEN = "<UDIM>"  # Blender's and Mari's stand-in for the tile number in a tile set's file name


def udim_tiles_of(ao_path: str) -> tuple[str, list[int]] | None:
    """(pattern, tile numbers) of the UDIM tile set that `ao_path` names (NAME_ao.<UDIM>.exr, or
    a NAME_ao.exr that is absent where NAME_ao.1001.exr and the like are), else None. The
    pattern holds UDIM_TOKEN where the number goes."""
    folder, base = os.path.split(os.fspath(ao_path))
    stem, ext = os.path.splitext(base)
    pattern = os.path.join(folder, stem.replace(f".{UDIM_TOKEN}", "") + f".{UDIM_TOKEN}" + ext)
    if UDIM_TOKEN not in base and os.path.exists(ao_path):
        return None
    head, tail = os.path.basename(pattern).split(UDIM_TOKEN)
    names = os.listdir(folder or ".") if os.path.isdir(folder or ".") else []
    tiles = sorted(int(f[len(head):-len(tail)]) for f in names
                   if f.startswith(head) and f.endswith(tail) and f[len(head):-len(tail)].isdigit()
                   and 1001 <= int(f[len(head):-len(tail)]) <= 9999)
    return (pattern, tiles) if tiles else None


@dataclass(frozen=True)
class Mosaic:
    """Where read_ao_maps put the tiles of a UDIM set in its one square image: tile number ->
    (column, row counted from the bottom, as v is) of a `side` x `side` grid of tiles."""

    side: int
    slots: dict

    def atlas(self, atlas: Atlas) -> Atlas:
        """`atlas` (the set's own UDIM UVs) with its UVs moved onto the mosaic, one vertex per
        face corner (a vertex on a tile edge may belong to faces of two tiles)."""
        tiles = udim_tiles(atlas.uv, atlas.faces)
        if tiles is None:
            raise InputError("the mesh's UVs are not on UDIM tiles, but its maps are a tile set")
        missing = sorted(set(np.unique(tiles).tolist()) - set(self.slots))
        if missing:
            raise InputError(f"the mesh has faces on UDIM tiles {missing} that the tile set lacks")
        own = np.array([[(t - 1001) % 10, (t - 1001) // 10] for t in tiles], dtype=np.float64)
        slot = np.array([self.slots[int(t)] for t in tiles], dtype=np.float64)
        corners = (atlas.uv[atlas.faces] - own[:, None, :] + slot[:, None, :]) / self.side
        return Atlas(atlas.vmapping[atlas.faces].reshape(-1), np.arange(corners.size // 2).reshape(-1, 3),
                     corners.reshape(-1, 2), atlas.source)


def read_ao_maps(ao_path: str) -> tuple[Maps, Mosaic | None]:
    """The Maps of NAME_ao.exr, or of a UDIM tile set (udim_tiles_of) as one square mosaic of its
    tiles in ascending order, row by row from the bottom (Mosaic says where each went and moves
    a mesh's UVs onto it). Returns (maps, None) for one texture, (maps, mosaic) for a set."""
    found = udim_tiles_of(ao_path)
    if found is None:
        return read_ao_exr(ao_path), None
    pattern, tiles = found
    side = int(np.ceil(np.sqrt(len(tiles))))
    slots = {t: (k % side, k // side) for k, t in enumerate(tiles)}
    first = read_ao_exr(pattern.replace(UDIM_TOKEN, str(tiles[0])))
    n, size = first.resolution, side * first.resolution
    F, err, cov = np.zeros((size, size), np.float32), np.zeros((size, size), np.float32), np.zeros((size, size), bool)
    B = np.zeros((size, size, 3), np.float32)
    for t in tiles:
        tile = first if t == tiles[0] else read_ao_exr(pattern.replace(UDIM_TOKEN, str(t)))
        if tile.resolution != n:
            raise InputError(f"{pattern.replace(UDIM_TOKEN, str(t))}: {tile.resolution}² differs from tile "
                             f"{tiles[0]}'s {n}² (a UDIM set has one size)")
        col, row = slots[t]
        block = np.s_[(side - 1 - row) * n:(side - row) * n, col * n:(col + 1) * n]
        F[block], B[block], err[block], cov[block] = tile.F, tile.B, tile.stderr, tile.coverage
    return Maps(F, B, err, cov), Mosaic(side, slots)


def texture_sets_of(folder: str, name: str) -> list | None:
    """The manifest's texture_sets entries of a texture-set bake NAME in `folder`, else None."""
    path = os.path.join(folder, f"{name}_manifest.json")
    if os.path.isfile(os.path.join(folder, f"{name}_ao.exr")) or not os.path.isfile(path):
        return None
    try:
        manifest = read_manifest(path)
    except (OSError, ValueError, RecursionError) as exc:
        raise InputError(f"{path}: cannot read manifest ({type(exc).__name__}: {exc})") from None
    entries = manifest.get("texture_sets") if isinstance(manifest, dict) else None
    if not isinstance(entries, list) or not entries:
        return None
    gltf = "gltf_asset" in manifest  # a glTF's sets are `usemtl SET` in NAME.obj, an OBJ's its materials
    return [dict(e, usemtl=e["name"] if gltf else (e.get("material") or DEFAULT_MATERIAL)) for e in entries]


def set_ao_files(name: str, entry: dict) -> list[tuple[int | None, str]]:
    """(UDIM tile or None, file name) of each NAME_SET_ao.exr of a texture set's manifest entry:
    one per tile (NAME_SET_ao.1001.exr, ...) for a set on UDIM tiles (its `udim` entry)."""
    base = f"{name}_{entry['name']}_ao.exr"
    tiles = (entry.get("udim") or {}).get("tiles")
    return [(t, tile_path(base, t)) for t in tiles] if tiles else [(None, base)]


def read_set_maps(folder: str, name: str, mesh: Mesh, atlas: Atlas) -> tuple[Maps, Atlas]:
    """A texture-set bake (NAME_SET_ao.exr per set, or per UDIM tile of a tiled set: set_ao_files;
    NAME.obj's `usemtl` saying whose faces are whose) as one square mosaic of its maps, side x
    side slots of the largest map's size (a smaller one's texels repeated to fill it), in
    manifest order (a set's tiles in turn) row by row from the bottom, and `atlas` with each
    face's UVs moved into its slot (a face wrapped by REPEAT: by the tile of its centroid; on a
    tiled set, the slot of that tile). For the preview: one texture, one mesh."""
    entries = texture_sets_of(folder, name)
    if entries is None:
        raise InputError(f"{os.path.join(folder, name)}_manifest.json: not a texture-set bake")
    slots = [(k, tile, f) for k, e in enumerate(entries) for tile, f in set_ao_files(name, e)]
    maps = [read_ao_exr(os.path.join(folder, f)) for _, _, f in slots]
    n, side = max(m.resolution for m in maps), int(np.ceil(np.sqrt(len(maps))))
    size = side * n
    F, err, cov = np.zeros((size, size), np.float32), np.zeros((size, size), np.float32), np.zeros((size, size), bool)
    B = np.zeros((size, size, 3), np.float32)
    for k, m in enumerate(maps):
        col, row = k % side, k // side
        rep = n // m.resolution
        block = np.s_[(side - 1 - row) * n:(side - row) * n, col * n:(col + 1) * n]
        for target, source in ((F, m.F), (B, m.B), (err, m.stderr), (cov, m.coverage)):
            target[block] = np.repeat(np.repeat(source, rep, axis=0), rep, axis=1)
    labels, used = face_materials([os.path.join(folder, f"{name}.obj")], mesh.vertices[atlas.faces])
    set_of = {e["usemtl"]: k for k, e in enumerate(entries)}
    slot_of = {(k, tile): i for i, (k, tile, _) in enumerate(slots)}
    corners = atlas.uv[atlas.faces]
    own = np.floor(corners.mean(axis=1))
    face_tile = (1001 + own[:, 0] + 10 * own[:, 1]).astype(np.int64).tolist()
    tiled = {k for k, tile, _ in slots if tile is not None}
    face_set = [set_of.get(used[m], -1) if m >= 0 else -1 for m in labels.tolist()]
    face_slot = np.array([slot_of.get((k, t if k in tiled else None), -1) for k, t in zip(face_set, face_tile)],
                         dtype=np.int64)
    if (face_slot < 0).any():
        raise InputError(f"{os.path.join(folder, name)}.obj: {int((face_slot < 0).sum())} faces belong to no "
                         "texture set (or set's UDIM tile) of the manifest")
    slot = np.column_stack([face_slot % side, face_slot // side]).astype(np.float64)
    moved = (corners - own[:, None, :] + slot[:, None, :]) / side
    return Maps(F, B, err, cov), Atlas(atlas.vmapping[atlas.faces].reshape(-1),
                                       np.arange(moved.size // 2).reshape(-1, 3), moved.reshape(-1, 2), atlas.source)


def read_bake(ao_path: str, geometry: bool = False) -> BakeView:
    """BakeView of the output folder holding `ao_path` (NAME_ao.exr).

    geometry : also load NAME.obj and re-rasterize the texels (needed by the reference only).
    Raises InputError naming the file that is missing or unusable.
    """
    folder, name, _ = split_ao_path(ao_path)
    maps, mosaic = read_ao_maps(ao_path)
    if mosaic is not None and geometry:
        raise InputError(f"{ao_path}: a UDIM tile set; its texels cannot be traced again as one texture")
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
        raise InputError(f"{path}: no such file (a bake folder's NAME.obj: the mesh and atlas its maps lie on)")
    mesh = read_mesh([path])
    if mesh.uv is None:
        raise InputError(f"{path}: has no texture coordinates; not an aobake NAME.obj")
    atlas = Atlas(np.arange(len(mesh.vertices)), mesh.faces, mesh.uv, "mesh")
    return mesh, atlas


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

