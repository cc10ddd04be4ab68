"""The files of a texture-set bake (pipeline's setbake.bake_sets): each set's maps at its own
resolution (NAME_SET_F.png, NAME_SET_ao.exr, ...), NAME.obj/.mtl on the mesh's own UVs with every
material at its own set's F, and for a glTF asset NAME.glb with every material at its own map.
"""

from __future__ import annotations

import os

import numpy as np

from .gltfwrite import write_asset_glb
from .images import file_bytes
from .mapfiles import warn_left_out, write_maps, write_tangent_maps
from .obj import write_obj
from .objasset import DEFAULT_MATERIAL, obj_layout


def write_texture_sets(outdir: str, result, settings) -> tuple[dict, dict]:
    """The maps of each texture set (pipeline.bake_sets), each at its own resolution, as
    NAME_SET_F.png, NAME_SET_ao.exr, ... (files keyed 'SET.F_png'); NAME.obj/.mtl on the mesh's
    own UVs with each material's map_Ka (map_ao) at its own set's F (a glTF's sets as `usemtl
    SET`); for a glTF asset NAME.glb with every material pointing at its own set's F. Returns
    (files, what the GLB added)."""
    warn_left_out(result, settings, "a texture-set bake writes its maps per set")
    files: dict = {}
    pngs, set_pngs = {}, {}
    b_png = settings.bent_space != "tangent"
    entries = result.extra["texture_sets"]
    for entry in entries:
        label, part = entry["name"], result.sets[entry["name"]]
        stem = f"{result.name}_{label}"
        written = write_maps(outdir, stem, part.maps, weighting=settings.weighting, b_png=b_png)
        if settings.bent_space != "object":
            written.update(write_tangent_maps(outdir, stem, part.Bt, settings.normal_convention))
        files.update({f"{label}.{k}": v for k, v in written.items()})
        set_pngs[label if result.asset is not None else entry["material"] or DEFAULT_MATERIAL] = \
            os.path.basename(written["F_png"])
        if result.asset is not None:
            pngs[entry["material"]] = (label, file_bytes(written["F_png"]))
    files.update(write_set_obj(outdir, result, set_pngs))
    if result.asset is None:  # an OBJ's sets: NAME.obj/.mtl (one GLB material per set is the glTF input's)
        return files, {}
    path = os.path.join(outdir, f"{result.name}.glb")
    report = write_asset_glb(path, result.asset, result.atlas.uv, result.atlas.faces, False, pngs,
                             tangents=settings.bent_space != "object" or settings.preset != "none", name=result.name)
    files["glb"] = path
    return files, report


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
