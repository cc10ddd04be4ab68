"""The map files of a bake, one texture's worth each: NAME[_PREFIX]_ao.exr (R, G, B = B, A = F,
coverage), _F.png, _B.png, _stderr.exr, _latlong.exr and the tangent-space _Bt.exr / _Bt.png,
with a UDIM tile's number before the extension (tile_path); and NAME.glb of a bake's mesh on its
atlas (write_mesh_glb). Written by the bake folder (exchange.bakedir) for one texture, each UDIM
tile and each texture set (exchange.setfiles).
"""

from __future__ import annotations

import logging
import os
from concurrent.futures import ThreadPoolExecutor, wait

import numpy as np

from ..atlas import Atlas
from ..env.latlong import LATLONG_CHANNELS, latlong_channels
from ..maps import Maps
from ..mesh import Mesh
from ..tangent.bent import to_convention
from ..tangent.mikktspace import vertex_tangents
from .glb import write_glb
from .images import write_exr, write_png16

AO_CHANNELS = ("R", "G", "B", "A", "coverage")  # coverage: 1 on charts, 0 in the gutter


def write_ao_exr(path: str, maps: Maps) -> None:
    """NAME_ao.exr layout (R, G, B = B, A = F, coverage)."""
    ao = np.concatenate([maps.B, maps.F[..., None], maps.coverage[..., None]], axis=-1)
    write_exr(path, ao, AO_CHANNELS)


def tile_path(path: str, tile: int | None) -> str:
    """The file of UDIM `tile` (1001, ...) of a map: NAME_F.png -> NAME_F.1001.png, Blender's and
    Mari's naming (path itself for None)."""
    if tile is None:
        return path
    stem, ext = os.path.splitext(path)
    return f"{stem}.{int(tile)}{ext}"


def write_maps(outdir: str, name: str, maps: Maps, prefix: str = "", weighting: str = "cosine",
               b_png: bool = True, tile: int | None = None) -> dict:
    """NAME_ao.exr (RGB = B, A = F, coverage), NAME_F.png, NAME_B.png (unless not `b_png`),
    NAME_stderr.exr and NAME_latlong.exr (env.latlong.LATLONG_DOC: lat-long u, v of B, mip level,
    cone of F by `weighting`); of a UDIM `tile`: NAME_F.1001.png and so on (tile_path)."""
    stem = os.path.join(outdir, f"{name}_{prefix}")
    files = {"ao_exr": f"{stem}ao.exr", "F_png": f"{stem}F.png", "B_png": f"{stem}B.png",
             "stderr_exr": f"{stem}stderr.exr", "latlong_exr": f"{stem}latlong.exr"}
    files = {k: tile_path(v, tile) for k, v in files.items()}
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


def write_bake_maps(outdir: str, name: str, bake, settings) -> dict:
    """The maps of a pipeline.TextureBake (write_maps, and write_tangent_maps where settings.bent_space
    asks) as NAME_F.png and so on; of a bake on UDIM tiles (its `tiles`), per tile: NAME_F.1001.png,
    keyed 'F_png.1001'."""
    b_png = settings.bent_space != "tangent"
    files: dict = {}
    for number, tile in sorted(bake.tiles.items()) if bake.tiles else [(None, bake)]:
        written = write_maps(outdir, name, tile.maps, weighting=settings.weighting, b_png=b_png, tile=number)
        if settings.bent_space != "object":
            written.update(write_tangent_maps(outdir, name, tile.Bt, settings.normal_convention, tile=number))
        files.update({k if number is None else f"{k}.{number}": v for k, v in written.items()})
    return files


def write_mesh_glb(path: str, mesh: Mesh, atlas: Atlas, tangents: np.ndarray | None = None,
                   occlusion_png: bytes | None = None, materials: list | None = None) -> None:
    """NAME.glb of `mesh` on `atlas`: the atlas vertices' positions, normals and UVs, and where
    `tangents` ((F, 3, 4) MikkTSpace per atlas face corner) is given their TANGENT, the vertices
    split where a vertex's corners have different ones (vertex_tangents); `occlusion_png` and
    `materials` as glb.write_glb's (materials' (F,) bool faces in atlas face order)."""
    positions, normals = mesh.vertices[atlas.vmapping], mesh.normals[atlas.vmapping]
    vmap, faces, corner_tangents = np.arange(len(positions)), atlas.faces, None
    if tangents is not None:
        vmap, faces, corner_tangents = vertex_tangents(tangents, atlas.faces)
    write_glb(path, positions[vmap], normals[vmap], faces, atlas.uv[vmap], occlusion_png=occlusion_png,
              tangents=corner_tangents, materials=materials)


BT_CHANNELS = ("R", "G", "B")  # NAME_Bt.exr: the unit tangent-space B


def write_tangent_maps(outdir: str, name: str, Bt: np.ndarray, convention: str, prefix: str = "",
                       tile: int | None = None) -> dict:
    """NAME_Bt.exr (float32 RGB = unit tangent-space B) and NAME_Bt.png (16-bit, 0.5 + 0.5 B).

    Bt : (R, R, 3) in the OpenGL convention (aobake.tangent.bent); 'directx' flips green in both."""
    stem = os.path.join(outdir, f"{name}_{prefix}")
    files = {"Bt_exr": tile_path(f"{stem}Bt.exr", tile), "Bt_png": tile_path(f"{stem}Bt.png", tile)}
    bt = to_convention(Bt, convention)
    in_parallel([lambda: write_exr(files["Bt_exr"], bt, BT_CHANNELS),
                 lambda: write_png16(files["Bt_png"], 0.5 + 0.5 * bt)])
    return files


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


def warn_left_out(result, settings, why: str) -> None:
    """Warn of the one-texture files (GL maps, presets, packed texture, misses) a bake of tiles or
    texture sets does not write."""
    left_out = [what for what, asked in (("--method both's GL maps", result.gl_maps is not None),
                                         ("--preset files", settings.preset != "none"),
                                         ("--pack-into", settings.pack_into is not None),
                                         ("NAME_misses.png", result.misses is not None)) if asked]
    if left_out:
        logging.getLogger("aobake").warning("%s: %s; not written: %s", result.name, why, ", ".join(left_out))
