"""Bakes in parts, one part after another so that memory holds one part's working set: the UDIM
tiles of kept UVs (bake_udim) and the texture sets of an asset's materials (bake_sets).

Each part is one pipeline.bake of the whole scene (everything occludes) limited to the part's
faces or tile; the caller passes that bake in as `bake_one` (pipeline.PartBaker: texture_bake
with the bake's inputs, progress and tracer bound), so this module returns data and writes
nothing, as pipeline does. What every part computes alike from the whole mesh (its tangents, its
occluders: Shared) is computed once, before the first part, and handed to each.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .atlas import Atlas
from .bakes import TextureBake
from .config import BakeSettings
from .exchange.gltfasset import Flat
from .mesh import Mesh
from .occlusion.occluders import SceneOccluders
from .progress import Stopwatch
from .raster import udim_tiles
from .texsets import SetPlan, TexSet, plan


@dataclass(frozen=True)
class Shared:
    """What every part of a bake in parts computes alike from the whole mesh and atlas, computed
    once (BakeOne.sharing) and the same arrays handed to each part's bake, whose maps are then
    those it would compute itself.

    tangents : (F, 3, 4) float32    the corner tangents of the atlas (pipeline.bake_tangents)
    occluders : SceneOccluders or None  the occluding scene beyond the mesh (pipeline.load_occluders);
                                    None: none asked for, or a high-to-low bake, whose parts load
                                    theirs around their projection's source
    """

    tangents: np.ndarray
    occluders: SceneOccluders | None


class BakeOne(Protocol):
    """The bake of one part (pipeline.PartBaker)."""

    def __call__(self, settings: BakeSettings, mesh: Mesh | None, **part) -> TextureBake:
        """texture_bake of one part: `part` is atlas=, and tile= or faces= and flat=."""

    def sharing(self, settings: BakeSettings, mesh: Mesh, atlas: Atlas, flat: Flat | None,
                watch: Stopwatch) -> BakeOne:
        """This bake with the Shared of `mesh` on `atlas` (`flat`: its asset) computed, timed on `watch`."""


def bake_udim(bake_one: BakeOne, settings: BakeSettings, mesh: Mesh | None, atlas: Atlas, tiles: list,
              before: dict | None = None) -> TextureBake:
    """A whole mesh's bake of kept UVs (`atlas`, the mesh's own) on UDIM tiles (bake_tiles), whose
    manifest figures are those of all its tiles: counts, F and stderr (set_totals, in `extra`), each
    tile's UV reuse (`extra['uv']`, a list in tile order) and the seconds of every tile's stages, of
    the Shared computed once for all and of `before` (the stages of the bake before it split into
    tiles: its load and unwrap) summed."""
    watch = Stopwatch()
    assert mesh is not None  # a whole mesh's tiles (a set's are bake_sets')
    result = bake_tiles(bake_one.sharing(settings, mesh, atlas, None, watch), settings, mesh, atlas, tiles)
    totals, seconds = set_totals({"udim": result})
    uv = [r.extra["uv"] for r in parts(result) if "uv" in r.extra]
    result.extra.update({**totals, **({"uv": uv} if uv else {})})
    result.extra["udim"].update(part_accounts(result))
    result.seconds = summed([seconds, before or {}, watch.seconds])
    result.info = trace_totals({"udim": result})
    return result


def bake_tiles(bake_one: BakeOne, settings: BakeSettings, mesh: Mesh | None, atlas: Atlas, tiles: list,
               faces: np.ndarray | None = None, flat: Flat | None = None) -> TextureBake:
    """One bake per UDIM tile of `atlas` (its faces moved into the unit square, the whole scene
    occluding), one after another. The result is the first tile's with all of them in `tiles`
    ({UDIM number: TextureBake}, each as baked), the seconds of all of them summed and an `udim`
    entry (the tiles and each one's faces). `faces` (F,) bool: those of a texture set only, whose
    tiles drop their points once baked (TextureBake.without_points); `flat`: its asset."""
    part = {} if faces is None else {"faces": faces, "flat": flat}
    results = {}
    for number in tiles:
        result = bake_one(settings, mesh, tile=number, atlas=atlas, **part)
        results[number] = result if faces is None else result.without_points()
    first = results[tiles[0]]
    per_face = udim_tiles(atlas.uv, atlas.faces if faces is None else atlas.faces[faces])
    udim = {"tiles": tiles, "faces": {str(t): int((per_face == t).sum()) for t in tiles}}
    return dataclasses.replace(first, tiles=results, seconds=summed([r.seconds for r in results.values()]),
                               extra={**first.extra, "udim": udim})


def bake_sets(bake_one: BakeOne, inputs, settings: BakeSettings, mesh: Mesh, flat: Flat | None,
              sets: list[TexSet], before: dict | None = None) -> TextureBake:
    """One texture set per material (texsets.select) of a glTF asset (`flat`) or OBJ input, each
    on the mesh's own UVs at its own resolution (texsets.plan), the whole scene occluding, one
    after another; a set whose own UVs lie on UDIM tiles (raster.udim_tiles) bakes one tile
    after another (bake_tiles). The returned bake carries all of them in `sets` ({name:
    TextureBake}, a tiled set's holding its tiles as a UDIM bake's does) and the seconds of
    every set's stages, of the Shared computed once for all and of `before` (the stages before
    the split: the asset's load) summed."""
    assert mesh.uv is not None  # texture sets need the mesh's own UVs
    atlas = Atlas(np.arange(len(mesh.vertices)), mesh.faces, mesh.uv, "mesh")
    plans = plan(mesh, sets, settings, str(inputs[0]) if inputs else "the mesh")
    own = None if flat is not None else mesh  # an asset's bake takes its mesh from `flat`
    watch = Stopwatch()
    bake_one = bake_one.sharing(settings, mesh, atlas, flat, watch)
    results = {}
    for s in sets:
        part_settings = settings.replace(resolution=plans[s.name].resolution)
        tiles = udim_tiles(mesh.uv, mesh.faces[s.faces])
        results[s.name] = (bake_one(part_settings, own, atlas=atlas, faces=s.faces, flat=flat).without_points()
                           if tiles is None else
                           bake_tiles(bake_one, part_settings, own, atlas, np.unique(tiles).tolist(), s.faces, flat))
    first, (totals, seconds) = results[sets[0].name], set_totals(results)  # totals: the manifest's counts and F
    entries = [set_entry(s, plans[s.name], results[s.name], flat is not None) for s in sets]
    # a tiled set's tiles and each set's UV reuse are in its own entry, not the first set's at the top
    extra = {k: v for k, v in first.extra.items() if k not in ("udim", "uv")}
    return dataclasses.replace(first, settings=settings, sets=results, set_faces={s.name: s.faces for s in sets},
                               seconds=summed([seconds, watch.seconds, before or {}]), tiles={},
                               extra={**extra, **totals, "texture_sets": entries}, info=trace_totals(results))


def parts(result: TextureBake) -> list[TextureBake]:
    """The bakes that hold a set's maps: its UDIM tiles' in tile order, else the set's own."""
    return [result.tiles[t] for t in sorted(result.tiles)] if result.tiles else [result]


def set_entry(s: TexSet, planned: SetPlan, result: TextureBake, gltf: bool) -> dict:
    """The manifest's entry of a set baked into `result` (a TextureBake): its name, material (a
    glTF's material index, an OBJ's material name; None for faces without one), faces,
    resolution and density (SetPlan), texels, rays and mean F over all its tiles, how it reused
    texels (raster.uv_reuse; of a set on UDIM tiles, a list with each tile's), its `udim` tiles
    (bake_tiles' entry) where it has them, and its own `adaptive` and `denoise` accounts where
    the bake has them (part_accounts)."""
    material = (s.label if s.label >= 0 else None) if gltf else s.material
    baked = parts(result)
    covered = np.concatenate([r.maps.F[r.maps.coverage] for r in baked])
    entry = {"name": s.name, "material": material, "faces": int(s.faces.sum()), **planned.entry(),
             "texels_covered": int(covered.size), "rays": int(sum(r.info.get("rays", 0) for r in baked)),
             "F_mean": float(covered.mean()) if covered.size else None,
             "uv": [r.extra.get("uv") for r in baked] if result.tiles else result.extra.get("uv")}
    if result.tiles:
        entry["udim"] = result.extra["udim"]
    return {**entry, **part_accounts(result)}


def set_totals(results: dict) -> tuple[dict, dict]:
    """(manifest fields, seconds) of all the sets of a bake ({name: TextureBake}): counts (the
    whole mesh's triangles; texels, points and rays summed), F and stderr over every covered
    texel of every set and tile, and each stage's seconds summed."""
    first = next(iter(results.values()))
    baked = [r for result in results.values() for r in parts(result)]
    F = np.concatenate([r.maps.F[r.maps.coverage] for r in baked])
    err = np.concatenate([r.maps.stderr[r.maps.coverage] for r in baked])
    seconds = summed([r.seconds for r in baked])
    counts = {"triangles": int(len(first.mesh.faces)), "texels_covered": int(F.size),
              "points": int(sum(r.n_points for r in baked)),
              "rays": int(sum(r.info.get("rays", 0) for r in baked))}
    stats = {"mean": float(F.mean()), "min": float(F.min()), "max": float(F.max())} if F.size else None
    return {"counts": counts, "F": stats, "stderr_mean": float(err.mean()) if F.size else None}, seconds


def trace_totals(results: dict) -> dict:
    """The manifest's `trace` entry of a bake in parts ({name: TextureBake}, sets or tiles): the
    first part's, with its rays, Embree seconds, skipped and contact points summed over every
    part, the rate over all their trace stages, `parts` (their number) and the `adaptive` and
    `denoise` accounts of all of them (adaptive_totals, denoise_totals; each part's own is in
    its texture set's or tile's entry, part_accounts)."""
    baked = [r for result in results.values() for r in parts(result)]
    info = dict(baked[0].info)
    for key in ("rays", "points_skipped_unoccludable", "points_in_contact"):
        if all(key in r.info for r in baked):
            info[key] = sum(r.info[key] for r in baked)
    info["embree_seconds"] = round(sum(r.info.get("embree_seconds", 0.0) for r in baked), 4)
    seconds = sum(r.seconds.get("trace", 0.0) for r in baked)
    info["rays_per_second"] = round(info.get("rays", 0) / seconds) if seconds > 0 else None
    info["parts"] = len(baked)
    if len(baked) > 1 and all("adaptive" in r.info for r in baked):
        info["adaptive"] = adaptive_totals([r.info["adaptive"] for r in baked])
    if len(baked) > 1 and all("denoise" in r.info for r in baked):
        texels = [int(r.maps.coverage.sum()) for r in baked]
        info["denoise"] = denoise_totals([r.info["denoise"] for r in baked], texels)
    return info


def part_accounts(result: TextureBake) -> dict:
    """A set's or tiled bake's own `adaptive` and `denoise` accounts for its manifest entry: its
    own (one bake), or a list with each tile's in tile order."""
    baked = parts(result)
    return {key: ([r.info[key] for r in baked] if result.tiles else baked[0].info[key])
            for key in ("adaptive", "denoise") if all(key in r.info for r in baked)}


def adaptive_totals(reports: list[dict]) -> dict:
    """The adaptive accounts (aobake.adaptive.adaptive_report) of several parts as one: rays,
    budgets and counts summed, the error over all their points (RMSE exactly; p99 as the
    largest part's, which bounds the whole's from above: no part has over 1% of its points
    beyond it), `parts_combined` saying which."""
    out = dict(reports[0])
    points = [r["rays_fixed_budget"] / max(r["max_samples"], 1) for r in reports]
    budget, saved = sum(r["rays_fixed_budget"] for r in reports), sum(r["rays_saved"] for r in reports)
    by: dict[str, int] = {}
    for r in reports:
        for k, m in r["points_by_samples"].items():
            by[k] = by.get(k, 0) + m
    out.update(rays_fixed_budget=budget, rays_saved=saved, saved_fraction=saved / max(budget, 1),
               rays_per_point=(budget - saved) / max(sum(points), 1),
               points_by_samples={k: by[k] for k in sorted(by, key=int)})
    for key in ("predicted_error", "estimated_error"):
        if all(key in r for r in reports):
            values = [r[key] for r in reports]
            out[key] = (round(float(np.sqrt(np.dot(points, np.square(values)) / max(sum(points), 1))), 6)
                        if out["error_metric"] == "rmse" else max(values))
    out["parts_combined"] = "rmse over every point" if out["error_metric"] == "rmse" else "p99: the largest part's"
    return out


def denoise_totals(infos: list[dict], texels: list[int]) -> dict:
    """The denoise accounts (aobake.denoise.denoise_maps) of several parts as one: the fewest
    passes, the noise factor and the stderr means over all their covered texels (`texels`, each
    part's count), the seconds summed and where the designs came from ({source: parts} where
    they differ). Each part's median radius is in its own entry."""
    weights = np.asarray(texels, dtype=np.float64)

    def mean(key: str):
        values = [i.get(key) for i in infos]
        if any(v is None for v in values) or weights.sum() == 0:
            return None
        return float(np.dot(weights, np.asarray(values, dtype=np.float64)) / weights.sum())

    sources = [i["design"] for i in infos]
    return {"method": infos[0]["method"], "passes": min(i["passes"] for i in infos),
            "noise_factor": round(mean("noise_factor") or 0.0, 4),
            "stderr_mean_before": mean("stderr_mean_before"), "stderr_mean_after": mean("stderr_mean_after"),
            "design": sources[0] if len(set(sources)) == 1 else {s: sources.count(s) for s in sorted(set(sources))},
            "design_seconds": round(sum(i["design_seconds"] for i in infos), 4),
            **({"seconds": round(sum(i["seconds"] for i in infos), 4)} if all("seconds" in i for i in infos) else {})}


def summed(seconds: list[dict]) -> dict:
    """{stage: seconds} of several bakes' stage timings added up, stage by stage."""
    out: dict = {}
    for part in seconds:
        for k, v in part.items():
            out[k] = out.get(k, 0.0) + v
    return out
