"""The files of a texture-set bake (pipeline's setbake.bake_sets): each set's maps at its own
resolution (NAME_SET_F.png, NAME_SET_ao.exr, ...), NAME.obj/.mtl on the mesh's own UVs with every
material at its own set's F, and for a glTF asset NAME.glb with every material at its own map.
"""

from __future__ import annotations

import logging
import os

import numpy as np

from .gltfwrite import write_asset_glb
from .images import file_bytes
from .mapfiles import warn_left_out, write_bake_maps, write_mesh_glb
from .obj import write_obj
from .objasset import DEFAULT_MATERIAL, obj_layout

log = logging.getLogger("aobake")


def write_texture_sets(outdir: str, result, settings) -> tuple[dict, dict]:
    """The maps of each texture set (setbake.bake_sets), each at its own resolution, as
    NAME_SET_F.png, NAME_SET_ao.exr, ... (files keyed 'SET.F_png'), a set on UDIM tiles one file
    per tile as a UDIM bake's (NAME_SET_F.1001.png, keyed 'SET.F_png.1001'); NAME.obj/.mtl on
    the mesh's own UVs with each material's map_Ka (map_ao) at its own set's F (a tiled set's
    first tile, as a UDIM bake's OBJ; a glTF's sets as `usemtl SET`); NAME.glb with every
    material pointing at its own set's F, but a tiled set's (warn_tiled_sets): a glTF asset's
    own document (exchange.gltfwrite), an OBJ's mesh with a material per set (write_set_glb).
    Returns (files, what a glTF's GLB added)."""
    warn_left_out(result, settings, "a texture-set bake writes its maps per set")
    files: dict = {}
    pngs, set_pngs = {}, {}
    entries = result.extra["texture_sets"]
    for entry in entries:
        label = entry["name"]
        written = write_bake_maps(outdir, f"{result.name}_{label}", result.sets[label], settings)
        files.update({f"{label}.{k}": v for k, v in written.items()})
        f_png = written["F_png"] if "F_png" in written else written[f"F_png.{min(result.sets[label].tiles)}"]
        set_pngs[label if result.asset is not None else entry["material"] or DEFAULT_MATERIAL] = \
            os.path.basename(f_png)
        if result.asset is not None and "udim" not in entry:
            pngs[entry["material"]] = (label, file_bytes(f_png))
    files.update(write_set_obj(outdir, result, set_pngs))
    warn_tiled_sets(result, entries)
    path = os.path.join(outdir, f"{result.name}.glb")
    files["glb"] = path
    if result.asset is None:  # an OBJ's sets: a GLB of the mesh, one material per set
        write_set_glb(path, result, entries, set_pngs)
        return files, {}
    report = write_asset_glb(path, result.asset, result.atlas.uv, result.atlas.faces, False, pngs,
                             tangents=settings.bent_space != "object" or settings.preset != "none", name=result.name)
    return files, report


def write_set_glb(path: str, result, entries: list, set_pngs: dict) -> None:
    """NAME.glb of an OBJ's texture sets: the mesh on its own UVs with its MikkTSpace TANGENT
    (mapfiles.write_mesh_glb, as bakedir.write_meshes writes a one-set bake's), one primitive per
    set under a material named as the set's OBJ material, whose occlusionTexture is its set's F
    (`set_pngs`: {material: F file name in the folder of `path`}); a set on UDIM tiles gets none
    (warn_tiled_sets)."""
    folder = os.path.dirname(path)
    materials = []
    for e in entries:
        material = e["material"] or DEFAULT_MATERIAL
        png = None if "udim" in e else file_bytes(os.path.join(folder, set_pngs[material]))
        materials.append((material, result.set_faces[e["name"]], png))
    write_mesh_glb(path, result.mesh, result.atlas, result.tangents, materials=materials)


def warn_tiled_sets(result, entries: list) -> None:
    """Warn of the sets on UDIM tiles, which NAME.glb cannot point at: glTF has no UDIM tiles (a
    material has one occlusionTexture, which is why a UDIM bake writes no NAME.glb), so their
    materials stay as they were (an OBJ's: without an occlusionTexture) and their AO is in the
    tile files only."""
    tiled = [e for e in entries if "udim" in e]
    if tiled:
        one = len(tiled) == 1
        log.warning("%s: texture set%s %s lie%s on UDIM tiles, which glTF cannot reference (a material has one "
                    "occlusionTexture; a UDIM bake writes no NAME.glb): %s.glb leaves %s without the baked AO; "
                    "%s %s", result.name, "" if one else "s",
                    ", ".join(f"{e['name']} ({', '.join(map(str, e['udim']['tiles']))})" for e in tiled),
                    "s" if one else "", result.name, "its material" if one else "their materials",
                    "its maps are" if one else "their maps are",
                    ", ".join(f"{result.name}_{e['name']}_F.<UDIM>.png" for e in tiled))


def write_set_obj(outdir: str, result, set_pngs: dict) -> dict:
    """NAME.obj/.mtl of a texture-set bake: the mesh on its own UVs, every material at its set's F
    (`set_pngs`: {material, or a glTF's set name: F file name}); a glTF's faces `usemtl SET`."""
    mesh, atlas = result.mesh, result.atlas
    files = {"obj": os.path.join(outdir, f"{result.name}.obj"), "mtl": os.path.join(outdir, f"{result.name}.mtl")}
    face_set = None
    if result.asset is not None:
        names = [e["name"] for e in result.extra["texture_sets"]]
        labels = np.zeros(len(atlas.faces), dtype=np.int64)
        for k, name in enumerate(names):
            labels[result.set_faces[name]] = k
        face_set = (labels, names)
    positions = mesh.vertices[atlas.vmapping]
    layout = obj_layout(result.inputs if result.asset is None else (), positions[atlas.faces], result.name,
                        os.path.dirname(outdir), None, next(iter(set_pngs.values())), set_pngs, face_set)
    write_obj(files["obj"], positions, mesh.normals[atlas.vmapping], atlas.uv, atlas.faces, layout=layout)
    return files
