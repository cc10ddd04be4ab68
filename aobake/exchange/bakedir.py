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
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..atlas import Atlas
from ..env.latlong import srgb
from ..errors import OutputError
from ..mesh import Mesh
from ..paths import check_name
from ..progress import Stopwatch
from .atomic import write_bytes
from .claims import Claim, check_outputs
from .engines import ORM, ao_channel, pack, packed_name, preset_images, read_pack_texture
from .folder import OutputFolder, output_folder
from .glb import write_glb
from .gltfasset import is_gltf, referenced_files
from .gltfpack import packed_images
from .gltfwrite import write_asset_glb
from .images import file_bytes, write_png8, write_png16
from .manifest import (
    bake_manifest,
    sha256_file,
    vertex_manifest,
)
from .mapfiles import (  # noqa: F401 - the map writers, re-exported for the bake folder's other writers
    AO_CHANNELS,
    BT_CHANNELS,
    in_parallel,
    tile_path,
    warn_left_out,
    write_ao_exr,
    write_bake_maps,
    write_maps,
    write_mesh_glb,
    write_tangent_maps,
)
from .obj import write_obj
from .objasset import obj_layout
from .ply import write_ply
from .setfiles import write_texture_sets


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


def write_meshes(outdir: str, name: str, mesh: Mesh, atlas: Atlas, f_png: str, F: np.ndarray,
                 tangents: np.ndarray | None = None, glb: bool = True, inputs=(),
                 final_folder: str | None = None) -> dict:
    """NAME.obj (+ .mtl) and NAME.glb with the atlas UVs: the GLB takes NAME_F.png (linear data)
    as its occlusionTexture; the OBJ's material takes NAME_F_preview.png, F sRGB-encoded, as its
    diffuse map, because OBJ viewers (Blender among them) read map_Kd as sRGB colour: with the
    linear NAME_F.png, F = 0.5 would show as albedo 0.21.

    tangents : (F, 3, 4) MikkTSpace per atlas face corner (aobake.tangent.bent.atlas_tangents), written as
        NAME.glb's TANGENT; the GLB's vertices split where a vertex's corners have different ones.
    inputs, final_folder : the bake's input meshes, whose OBJ groups and materials NAME.obj/.mtl
        keep (exchange.objasset), and the folder the files end in (default `outdir`).
    """
    positions = mesh.vertices[atlas.vmapping]
    normals = mesh.normals[atlas.vmapping]
    files = {"obj": os.path.join(outdir, f"{name}.obj"), "mtl": os.path.join(outdir, f"{name}.mtl"),
             "glb": os.path.join(outdir, f"{name}.glb"), "F_preview_png": os.path.join(outdir, f"{name}_F_preview.png")}
    png = file_bytes(f_png)
    layout = obj_layout(inputs, positions[atlas.faces], name, final_folder or outdir,
                        os.path.basename(files["F_preview_png"]), os.path.basename(f_png))
    in_parallel([
        lambda: write_png8(files["F_preview_png"], srgb(F)),
        lambda: write_obj(files["obj"], positions, normals, atlas.uv, atlas.faces, layout=layout),
        *([lambda: write_mesh_glb(files["glb"], mesh, atlas, tangents, occlusion_png=png)] if glb else []),
    ])
    if not glb:
        del files["glb"]
    return files


def write_asset(outdir: str, result, f_png: str) -> tuple[dict, dict]:
    """NAME.glb of a glTF input baked as an asset (exchange.gltfwrite), with --pack-into orm its
    ORM images beside it (exchange.gltfpack): ({key: path}, what was added)."""
    files = {"glb": os.path.join(outdir, f"{result.name}.glb")}
    png = file_bytes(f_png)
    s = result.settings
    new_set = result.atlas.source != "mesh"
    packed = packed_images(result.asset.asset, result.maps.F, result.name) if s.pack_into == ORM else []
    for image in packed:  # NAME_ORM.png -> key ORM_png, NAME_ORM_3.png -> ORM_3_png
        files[f"{image.name[len(result.name) + 1:-4]}_png"] = os.path.join(outdir, image.name)
        write_bytes(files[f"{image.name[len(result.name) + 1:-4]}_png"], image.png)
    report = write_asset_glb(files["glb"], result.asset, result.atlas.uv, result.atlas.faces, new_set,
                             png, tangents=s.bent_space != "object" or s.preset != "none", name=result.name,
                             packed=tuple(packed))
    if packed:
        report["orm"] = [{"file": p.name, "materials": "without metallicRoughnessTexture" if p.materials is None
                          else list(p.materials), "from_image": p.image} for p in packed]
    return files, report


@dataclass(frozen=True)
class WrittenBake:
    """A bake folder as write_bake wrote it.

    bake : the pipeline.TextureBake or pipeline.VertexBake written
    files : {key: path} of every file written, the manifest's included
    manifest : dict, the NAME_manifest.json written
    """

    bake: Any
    files: dict
    manifest: dict


def write_bake(outdir: str, result, manifest_extra: dict | None = None) -> WrittenBake:
    """Write a pipeline.TextureBake or VertexBake as a bake folder; returns what it wrote.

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
    texture = read_pack_texture(settings.pack_into) if settings.pack_into not in (None, ORM) else None  # fail now
    with output_folder(outdir) as out:
        files, manifest = _write_bake_files(out.stage, result, settings, texture, manifest_extra, out)
    return WrittenBake(result, out.final(files), manifest)


def check_inputs_kept(outdir: str, name: str, inputs) -> None:
    """OutputError when a file of the bake folder (NAME.*, NAME_*) would replace an input or a
    file an input glTF names (its .bin, its images): `aobake bake hero.glb -o .` wrote its
    NAME.glb over hero.glb itself. The inputs are only read (claims.check_outputs, which the
    commands call with all their inputs before any work)."""
    paths = [os.fspath(p) for p in inputs]
    paths += [f for p in paths if is_gltf(p) for f in referenced_files(p)]
    check_outputs(paths, claims=[Claim.bake(outdir, name)], others=False)


def _write_bake_files(outdir: str, result, settings, texture, manifest_extra, out: OutputFolder):
    """Every file of the bake folder into `outdir` (out's staging folder), the manifest last."""
    watch = Stopwatch()
    asset_report: dict = {}
    with watch("write"):
        if settings.per_vertex:
            files = write_vertex_bake(outdir, result.name, result)
        elif getattr(result, "tiles", None):
            files = write_udim_tiles(outdir, result, settings)
        elif getattr(result, "sets", None):
            files, asset_report = write_texture_sets(outdir, result, settings)
        else:
            files = write_bake_maps(outdir, result.name, result, settings)
            if result.gl_maps is not None:
                b_png = settings.bent_space != "tangent"
                gl_files = write_maps(outdir, result.name, result.gl_maps, prefix="gl_",
                                      weighting=settings.weighting, b_png=b_png)
                if settings.bent_space != "object":
                    gl_files.update(write_tangent_maps(outdir, result.name, result.gl_Bt, settings.normal_convention,
                                                       prefix="gl_"))
                files.update({f"gl_{k}": v for k, v in gl_files.items()})
            files.update(write_engine_files(outdir, result.name, result, texture))
            if result.misses is not None:
                files["misses_png"] = write_misses(outdir, result.name, result.misses)
            asset = getattr(result, "asset", None)
            files.update(write_meshes(outdir, result.name, result.mesh, result.atlas, files["F_png"],
                                      result.maps.F, result.tangents, glb=asset is None, inputs=result.inputs,
                                      final_folder=os.path.dirname(outdir)))
            if asset is not None:
                glb_files, asset_report = write_asset(outdir, result, files["F_png"])
                files.update(glb_files)
    seconds = {**result.seconds, **watch.seconds}
    manifest = (vertex_manifest(result, seconds, files) if settings.per_vertex else
                bake_manifest(result, seconds, files))
    if texture is not None:
        manifest["packed_from"] = {"path": os.path.abspath(settings.pack_into),
                                   "sha256": sha256_file(settings.pack_into),
                                   "channel": "RGBA"[ao_channel(settings.preset)]}
    if not settings.per_vertex and result.asset is not None:
        manifest["gltf_asset"] = asset_report
    manifest.update(result.extra)
    manifest.update(manifest_extra or {})
    files["manifest"] = out.write_manifest(f"{result.name}_manifest.json", manifest)
    return files, manifest


def write_udim_tiles(outdir: str, result, settings) -> dict:
    """The maps of a UDIM bake (pipeline.bake_udim), one file per tile and map (NAME_F.1001.png,
    NAME_ao.1001.exr, ...; files keyed 'F_png.1001'), and NAME.obj with the mesh's own UVs. No
    NAME.glb: glTF has no UDIM tiles (one occlusionTexture per material)."""
    warn_left_out(result, settings, "a UDIM bake writes its maps per tile")
    files = write_bake_maps(outdir, result.name, result, settings)
    first = min(result.tiles)
    files.update(write_meshes(outdir, result.name, result.mesh, result.atlas, files[f"F_png.{first}"],
                              result.tiles[first].maps.F, glb=False))
    return files


def write_vertex_bake(outdir: str, name: str, result) -> dict:
    """NAME.glb (COLOR_0 = F, _BENT_NORMAL = B) and NAME.ply of a per-vertex bake."""
    mesh = result.mesh
    files = {"glb": os.path.join(outdir, f"{name}.glb"), "ply": os.path.join(outdir, f"{name}.ply")}
    color = np.repeat(result.F[:, None], 3, axis=1)
    write_glb(files["glb"], mesh.vertices, mesh.normals, mesh.faces,
              attributes={"COLOR_0": color, "_BENT_NORMAL": result.B})
    write_ply(files["ply"], mesh.vertices, mesh.normals, mesh.faces, result.F, result.B)
    return files
