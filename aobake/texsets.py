"""Texture sets: which faces bake into which set of maps, and at what resolution.

One code path for every input that names materials (a glTF's materials, an OBJ's `usemtl`):
the caller gives each face's material label and the materials' names; `select` decides whether
the bake is one set per material (--texture-sets material, or auto where the materials' UVs
overlap each other and each material's own UVs are bakeable) and `plan` gives each set its
resolution by texel density (--texel-density, config.density).

Density of a set at resolution r: r * sqrt(uv_area / world_area) texels per scene unit, where
world_area is the 3-D area of the set's faces that have UV area (those without hold no texel)
and uv_area the part of the unit square they
cover: the sum of their UV areas (which a REPEAT wrap does not change) divided by the mean
number of faces over each covered texel centre at SET_CHECK_RESOLUTION² (mirrored or stacked
islands share their texels, so each of them gets half). -r R is the largest; a set takes the
smallest of R, R/2, R/4, ... (not below MIN_SET_RESOLUTION) that reaches its target: its own
NAME=D (the material's name or the set's), else the asset's D, else the density the neediest
set reaches at R (it gets R; every set gets at least that density).
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass

import numpy as np

from .atlas import uv_double_areas
from .config import BakeSettings
from .config.density import Density
from .config.density import parse as parse_density
from .errors import InputError
from .exchange.objasset import face_materials, read_obj_input
from .mesh import Mesh
from .raster import center_coverage_count, udim_tiles
from .unwrap import FLAT_UV, uv_problem

log = logging.getLogger("aobake")

SET_CHECK_RESOLUTION = 256  # texels square of the check whether materials share UV space
MIN_SET_RESOLUTION = 32  # a set's maps are not made smaller than this by its density
OWN_OVERLAP_MAX = 0.25  # --uv auto: mirrored islands up to this part of a material's texels keep its set
DENSITY_TOLERANCE = 1e-9  # relative: R/2 reaching exactly the target counts as reaching it


@dataclass(frozen=True)
class TexSet:
    """One texture set.

    name : str            file-safe and unique (NAME_<name>_F.png)
    material : str | None the material's own name (None: faces without one, set 'default')
    label : int           the material label its faces carry (-1: none)
    faces : (F,) bool     the mesh faces it holds
    """

    name: str
    material: str | None
    label: int
    faces: np.ndarray


def file_safe(raw: str, fallback: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "_", raw).strip("_") or fallback


def material_sets(labels: np.ndarray, names: list) -> list[TexSet]:
    """The sets of per-face material labels (F,) int (-1: no material) indexing `names` (a
    material's name, or None for one without), in label order; names made file-safe and
    unique ('material N' where a material has none, 'default' for faces without one)."""
    out: list[TexSet] = []
    taken: set = set()
    for m in np.unique(labels).tolist():
        raw = None if m < 0 else names[m]
        name = "default" if m < 0 else file_safe(raw or "", f"material{m}")
        while name in taken:
            name += f"_{m}"
        taken.add(name)
        out.append(TexSet(name, raw, int(m), labels == m))
    return out


def submesh(mesh: Mesh, faces: np.ndarray) -> Mesh:
    """The faces (F,) bool of `mesh` on the vertices they use only (so that a check of the UVs'
    range sees the set's own)."""
    used, tri = np.unique(mesh.faces[faces], return_inverse=True)
    return Mesh(mesh.vertices[used], tri.reshape(-1, 3), mesh.normals[used],
                None if mesh.uv is None else mesh.uv[used], mesh.sources)


def select(mesh: Mesh, labels: np.ndarray, names: list, settings: BakeSettings, where: str) -> list[TexSet] | None:
    """The texture sets of a bake on the mesh's own UVs, or None for one set: --texture-sets
    material (InputError naming `where` when a material's UVs are not bakeable), or auto where
    they overlap each other (more than a few texels at SET_CHECK_RESOLUTION² of one tile
    covered by two materials) and each material's own UVs are bakeable (unwrap.uv_problem; and
    under --uv auto, at most OWN_OVERLAP_MAX of its texels covered twice). A material whose own
    UVs lie on UDIM tiles (raster.udim_tiles) is a set of tiles (pipeline's setbake bakes each).
    Needs UVs and two materials or more."""
    if settings.texture_sets == "single" or settings.uv == "xatlas" or mesh.uv is None:
        return None
    sets = material_sets(labels, names)
    if len(sets) < 2:
        return None
    # a material's own mirrored or stacked islands are baked by the mean of their faces (raster's
    # overlap rule, counted in the set's manifest entry); --strict-uv refuses them
    loose = not settings.strict_uv
    problems = {s.name: uv_problem(submesh(mesh, s.faces), settings.resolution, flat_ok=True, reuse_ok=loose,
                                   wrap_ok=loose) for s in sets}
    counts = {s.name: tile_counts(mesh.uv, mesh.faces[s.faces], SET_CHECK_RESOLUTION)
              for s in sets if problems[s.name] is None}
    bad = {k: v for k, v in problems.items() if v is not None}
    if settings.texture_sets == "material":
        if bad:
            name, problem = next(iter(bad.items()))
            raise InputError(f"{where}: --texture-sets material: material {name}'s UVs: {problem}")
        return sets
    if bad or (settings.uv != "keep" and any(own_overlap(np.stack(list(c.values()))) > OWN_OVERLAP_MAX
                                             for c in counts.values())):
        return None  # under --uv auto, a material mostly stacked on itself (a tiling) is unwrapped instead
    shared = covered = 0
    for tile in {t for c in counts.values() for t in c}:  # texels two materials cover in the same tile
        materials = np.sum([c[tile] > 0 for c in counts.values() if tile in c], axis=0)
        shared, covered = shared + int((materials > 1).sum()), covered + int((materials > 0).sum())
    return sets if shared > max(4, covered // 10000) else None


def tile_counts(uv: np.ndarray, faces: np.ndarray, resolution: int) -> dict[int, np.ndarray]:
    """{UDIM tile: (resolution, resolution) count of the faces (F, 3) over each texel centre}
    (raster.center_coverage_count): a layout on one tile (wrapped as REPEAT) counts as tile 1001."""
    count = center_coverage_count(uv, faces, resolution)
    tiles = udim_tiles(uv, faces)
    if tiles is None:
        return {1001: count}
    return dict(zip(np.unique(tiles).tolist(), count))


def own_overlap(count: np.ndarray) -> float:
    """The fraction of a material's covered texel centres that two of its faces or more cover
    (count: center_coverage_count's, of one tile or stacked tiles)."""
    covered = int((count > 0).sum())
    return int((count > 1).sum()) / covered if covered else 0.0


def set_areas(mesh: Mesh, faces: np.ndarray) -> tuple[float, float]:
    """(uv_area, world_area) of the faces (F,) bool of `mesh` (the module's note)."""
    assert mesh.uv is not None  # texture sets are baked on the mesh's own UVs
    tri = mesh.faces[faces]
    double = uv_double_areas(mesh.uv, tri)
    tri = tri[double > FLAT_UV]  # faces with no UV area hold no texel (a plate that only occludes)
    p = mesh.vertices[tri]
    world = float(0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum())
    total = float(0.5 * double[double > FLAT_UV].sum())
    count = center_coverage_count(mesh.uv, tri, SET_CHECK_RESOLUTION)
    covered = count[count > 0]
    multiplicity = float(covered.mean()) if covered.size else 1.0
    return total / max(multiplicity, 1.0), world


@dataclass(frozen=True)
class SetPlan:
    """A set's resolution and what it gives: resolution (texels square), texels_per_unit
    reached there, target (texels per scene unit asked for, or reached by the neediest set),
    uv_area and world_area (set_areas)."""

    resolution: int
    texels_per_unit: float
    target: float
    uv_area: float
    world_area: float

    def entry(self) -> dict:
        """The manifest's figures of the set."""
        return {"resolution": self.resolution, "texels_per_unit": round_sig(self.texels_per_unit),
                "target_texels_per_unit": round_sig(self.target), "uv_area": round_sig(self.uv_area),
                "world_area": round_sig(self.world_area)}


def round_sig(x: float, digits: int = 6) -> float:
    return float(f"{x:.{digits}g}")


def candidates(R: int) -> list[int]:
    """R, R/2, R/4, ... down to MIN_SET_RESOLUTION (R alone when it is smaller), smallest first."""
    out = [R]
    while out[-1] // 2 >= MIN_SET_RESOLUTION and out[-1] % 2 == 0:
        out.append(out[-1] // 2)
    return out[::-1]


def plan(mesh: Mesh, sets: list[TexSet], settings: BakeSettings, where: str) -> dict[str, SetPlan]:
    """{set name: SetPlan}: each set's resolution by texel density (the module's note), with a
    warning for each set that -r cannot give its target."""
    density = parse_density(settings.texel_density)
    named = Density(None, density.named)  # NAME=D entries alone: the material's name, then the set's
    R = settings.resolution
    areas = {s.name: set_areas(mesh, s.faces) for s in sets}
    per_res = {k: math.sqrt(uv / world) if uv > 0 and world > 0 else math.inf for k, (uv, world) in areas.items()}
    neediest = min(per_res.values()) * R
    out = {}
    for s in sets:
        target = next((d for d in (named.for_name(n) for n in (s.material, s.name) if n) if d is not None),
                      density.asset)
        target = neediest if target is None else target
        reach = [r for r in candidates(R) if r * per_res[s.name] >= target * (1 - DENSITY_TOLERANCE)]
        r = reach[0] if reach else R
        if not reach:
            log.warning("%s: texture set %s reaches %.4g texels per scene unit at -r %d, less than the %.4g asked "
                        "for (it needs -r %d or more)", where, s.name, R * per_res[s.name], R, target,
                        math.ceil(target / per_res[s.name]))
        out[s.name] = SetPlan(r, r * per_res[s.name], target, *areas[s.name])
    return out


def obj_sets(inputs, mesh: Mesh, settings: BakeSettings) -> list[TexSet] | None:
    """The texture sets of a bake of OBJ inputs by their `usemtl` materials (select), or None."""
    if (settings.texture_sets == "single" or settings.uv == "xatlas" or mesh.uv is None
            or not any(str(p).lower().endswith(".obj") for p in inputs)):
        return None
    objs = [p for p in inputs if str(p).lower().endswith(".obj")]
    try:  # the parse is kept for the faces' materials below, --texel-density's objects and NAME.obj
        materials = {state[3] for p in objs for state in read_obj_input(str(p)).states if state[3]}
    except (ValueError, IndexError):  # the mesh reader took what this parse cannot: one set, as NAME.obj says
        return None
    if len(materials) < 2:
        return None  # one material or none: one set, without matching every face to the file
    labels, names = face_materials(inputs, mesh.vertices[mesh.faces])
    return select(mesh, labels, names, settings, ", ".join(map(str, inputs)))

