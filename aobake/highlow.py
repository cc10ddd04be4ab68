"""The high-to-low stage of a bake: the source meshes found (--from, --from-rule), the cage made
(checked against the target's topology before the source loads), one projection ray per target
texel point (aobake.projection), and what the trace then sees (`Projected`).
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass

import numpy as np

from .config import BakeSettings
from .embreescene import shared_scene
from .errors import InputError
from .exchange.manifest import sha256_file
from .exchange.meshfile import SUFFIXES, read_mesh
from .mesh import Mesh
from .progress import NULL_PROGRESS, Stopwatch
from .projection import (
    Cage,
    Projection,
    auto_cage_distance,
    cage_advice,
    cage_rays,
    check_cage_reach,
    intersect,
    nearest_source,
    project,
)
from .surface import Texels

log = logging.getLogger("aobake")


@dataclass(frozen=True)
class Projected:
    """A high-to-low bake's projection: the source, what occludes, the source points traced.

    source : Mesh           the detailed mesh (every --from file, one scene)
    occluding : Mesh        what the trace sees: the source, with --low-occludes the source then
                            the target (source faces first, so the points' faces index both)
    projection : Projection the source points of the target's texel points, and the misses
    cage : Cage
    paths : list of str     the source files
    seconds : float         wall time of the projection (rays, hits, source points)
    embree_seconds : float  of which inside Embree's INTERSECT queries, summed over threads
    bvh_seconds : float     of which building the source's BVH
    """

    source: Mesh
    occluding: Mesh
    projection: Projection
    cage: Cage
    paths: list
    seconds: float
    embree_seconds: float
    bvh_seconds: float

    def report(self, trace_info: dict) -> dict:
        """The manifest's `projection` entry: sources, cage, misses, the projection rays' cost."""
        out = {"sources": [{"path": p, "sha256": sha256_file(p) if os.path.isfile(p) else None}
                           for p in self.paths],
               "source_triangles": int(len(self.source.faces)), "cage": self.cage.describe(),
               "low_occludes": len(self.occluding.faces) != len(self.source.faces),
               **self.projection.summary(), "seconds": round(self.seconds, 4),
               "embree_seconds": round(self.embree_seconds, 4), "bvh_seconds": round(self.bvh_seconds, 4)}
        cage_path = self.cage.mesh.sources[0] if self.cage.mesh is not None and self.cage.mesh.sources else None
        if cage_path is not None and os.path.isfile(cage_path):
            out["cage_file"] = {"path": cage_path, "sha256": sha256_file(cage_path)}
        ao_rays, ao_seconds = trace_info.get("rays"), trace_info.get("embree_seconds")
        if ao_rays and ao_seconds and out["rays"]:
            # Embree time of one projection ray (INTERSECT) against one AO ray (OCCLUDED), and of
            # all projection rays against all AO rays (the AO figure holds its own BVH build)
            out["cost_per_ray_vs_ao_ray"] = round((self.embree_seconds / out["rays"]) / (ao_seconds / ao_rays), 3)
            out["cost_vs_ao_rays"] = round(self.embree_seconds / ao_seconds, 5)
        return out


def source_paths(inputs, settings: BakeSettings) -> list[str]:
    """The source meshes of a high-to-low bake: --from, or --from-rule's namesakes of the inputs.

    With the rule LOW:HIGH, each input whose name (without extension) ends in LOW bakes from the
    file beside it whose name ends in HIGH instead (same extension first, then any mesh format).
    InputError names an input the rule does not fit or whose namesake is missing.
    """
    if settings.sources:
        return list(settings.sources)
    if settings.from_rule is None:
        return []
    low, high = settings.from_rule.split(":")
    out = []
    for path in map(str, inputs):
        folder, base = os.path.split(path)
        stem, ext = os.path.splitext(base)
        if not stem.endswith(low) or stem == low:
            raise InputError(f"{path}: its name does not end in {low!r} (--from-rule {settings.from_rule})")
        twin = stem[: -len(low)] + high
        candidates = [os.path.join(folder, twin + e) for e in (ext, *SUFFIXES, *(x.upper() for x in SUFFIXES))]
        found = next((c for c in candidates if os.path.isfile(c)), None)
        if found is None:
            raise InputError(f"{path}: --from-rule {settings.from_rule} finds no {twin}.* beside it")
        out.append(found)
    return out


def projection_stage(inputs, target: Mesh, texels: Texels, settings: BakeSettings, progress=NULL_PROGRESS,
                     watch: Stopwatch | None = None, cage: Cage | None = None, name: str = "NAME") -> Projected:
    """Load the cage (unless given: make_cage's) before the source, cast one projection ray per
    target texel point; times 'load_source' and 'projection'. Misses are logged as a warning (all
    of them too: the bake then holds F = 0 and says so) naming `name`_misses.png, with cage_advice."""
    watch = watch or Stopwatch()
    paths = source_paths(inputs, settings)
    with watch("load_source"):
        cage = cage if cage is not None else make_cage(target, settings)  # a wrong cage fails first
        source = read_mesh(paths)
    with watch("projection"):
        progress.start("projection", len(texels))
        t0 = time.perf_counter()
        rays = cage_rays(target, texels, cage)
        scene = shared_scene(source, robust=True)[0]  # a set's or tile's next part finds it built
        face, bary, t, embree_seconds, bvh_seconds = intersect(scene, rays, settings.threads)
        seconds = time.perf_counter() - t0
        projection = project(source, texels, rays, face, bary, t)
        progress.advance(len(texels))
        progress.finish()
    summary = projection.summary()
    where = f"cage front {cage.front:g}, back {cage.back:g}" if cage.mesh is None else f"cage {settings.cage}"
    misses = f"{name}_misses.png"
    if summary["points_missed"]:  # where the source lies for the missed points: the cage they need
        reach = float(np.linalg.norm(np.ptp(np.concatenate([source.vertices, target.vertices]), axis=0)))
        advice = cage_advice(cage, nearest_source(scene, rays, ~projection.hit, reach, settings.threads))
    if not projection.hit.any():
        log.warning("%s: no projection ray from the target's texels reached the source within the cage (%s): "
                    "every texel is a miss (F = 0, B = the target's normal; %s is white); %s", ", ".join(paths),
                    where, misses, advice)
    elif summary["texels_missed"]:
        log.warning("%d of %d texels (%.2f%%) found no source within the cage (%s): filled from their "
                    "neighbours, shown in %s; %s", summary["texels_missed"], summary["texels"],
                    100 * summary["miss_fraction"], where, misses, advice)
    occluding = source
    if settings.low_occludes:
        occluding = Mesh(np.concatenate([source.vertices, target.vertices]),
                         np.concatenate([source.faces, target.faces + len(source.vertices)]),
                         np.concatenate([source.normals, target.normals]), None, source.sources + target.sources)
    return Projected(source, occluding, projection, cage, paths, seconds, embree_seconds, bvh_seconds)


def make_cage(target: Mesh, settings: BakeSettings) -> Cage:
    """The Cage the settings describe; a cage mesh must have the target's faces, in order."""
    if settings.cage is not None:
        cage_mesh = read_mesh([settings.cage])
        if len(cage_mesh.faces) != len(target.faces):
            raise InputError(f"{settings.cage}: a cage needs the target's topology: it has {len(cage_mesh.faces)} "
                             f"faces, the target {len(target.faces)}")
        if not np.abs(cage_mesh.vertices[cage_mesh.faces] - target.vertices[target.faces]).any():
            raise InputError(f"{settings.cage}: the cage is the target itself (no vertex pushed out): its rays "
                             "have no length and find no source; push it outwards, or give --cage-distance")
        offset = (cage_mesh.vertices[cage_mesh.faces] - target.vertices[target.faces]).mean(axis=1)
        inside = int((np.einsum("fd,fd->f", offset, target.face_normals()) < 0).sum())
        if inside:
            log.warning("%s: %d of %d cage faces lie inside the target (a cage is the target pushed outwards; are "
                        "its faces in the target's order?)", settings.cage, inside, len(target.faces))
        return Cage(0.0, settings.cage_back, cage_mesh)
    if settings.cage_distance is not None:
        return check_cage_reach(target, Cage(settings.cage_distance, settings.cage_distance))
    if settings.cage_front is not None and settings.cage_back is not None:
        return check_cage_reach(target, Cage(settings.cage_front, settings.cage_back))
    d = auto_cage_distance(target)
    return Cage(d, d)
