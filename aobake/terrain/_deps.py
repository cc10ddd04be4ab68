"""The one place where aobake.terrain imports the rest of aobake.

Everything terrain needs from the core: the mesh type, the Embree adapter and its per-vertex
trace, the per-vertex bake's points and reduction, the writers, the sampler, the preview camera
and the errors.
"""

from __future__ import annotations

import numpy as np

from .._version import __version__
from ..config import BakeSettings, TerrainOptions
from ..embreescene import OcclusionScene, shared_scene
from ..errors import AobakeError, BackendUnavailable, ConfigError, Field, InputError, OutputError, SettingError
from ..exchange.folder import OutputFolder, output_folder
from ..exchange.glb import write_glb
from ..exchange.images import write_png8
from ..exchange.manifest import versions
from ..exchange.ply import write_ply
from ..exchange.volume import read_volume
from ..mesh import Mesh
from ..paths import name_problem
from ..preview.grid import grid
from ..preview.views import KEY_AMBIENT, camera, key_light, pixel_directions
from ..progress import NULL_PROGRESS
from ..sampling import hash_uniform, hemisphere_directions
from ..trace import trace
from ..vertexbake import reduce_to_vertices, vertex_points

__all__ = ["KEY_AMBIENT", "NULL_PROGRESS", "AobakeError", "BackendUnavailable", "BakeSettings", "ConfigError", "Field",
           "InputError", "Mesh", "OutputError", "OutputFolder", "SettingError", "TerrainOptions", "aobake_version",
           "camera_rays", "first_hits", "grid", "hash_uniform", "hemisphere_directions", "key_light",
           "name_problem", "occlusion_scene", "output_folder", "read_volume", "trace_vertices", "versions",
           "write_glb", "write_ply", "write_png8"]


def trace_vertices(mesh: Mesh, settings: BakeSettings):
    """Per-vertex RT bake of `mesh` as `aobake bake --per-vertex` does it: dual-cell points,
    Embree occlusion (aobake.trace), area-weighted reduction. Returns (F, B, stderr, rays)."""
    points, owner, weight = vertex_points(mesh)
    sums, stats = trace(mesh, points, settings)
    F, B, err = reduce_to_vertices(owner, weight, sums, len(mesh.vertices))
    return F, B, err, int(stats.rays)


def occlusion_scene(mesh: Mesh) -> OcclusionScene:
    """The Embree adapter (aobake.embreescene.OcclusionScene) of a mesh, shared in this process."""
    return shared_scene(mesh)[0]


def first_hits(scene: OcclusionScene, origins: np.ndarray, directions: np.ndarray):
    """Face ids (-1: miss) and barycentric (u, v) of the first hits of rays (recentred origins)."""
    hits = scene.first_hits(origins, directions)
    return hits.face, hits.bary[:, 1], hits.bary[:, 2]


def camera_rays(center: np.ndarray, radius: float, azimuth: float, elevation: float, size: int):
    """The previews' one camera (aobake.preview.views): origins and unit directions (size², 3),
    row-major from the top, and the (3,) unit direction towards its key light."""
    cam = camera(center, radius, azimuth, elevation)
    d = pixel_directions(cam, size).reshape(-1, 3)
    return np.broadcast_to(cam.eye, d.shape).copy(), d, key_light(cam)


def aobake_version() -> str:
    return __version__
