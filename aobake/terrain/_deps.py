"""The one place where aobake.terrain imports the rest of aobake (repoint here when modules move).

Everything terrain needs from the core: the mesh type, the Embree adapter and its per-vertex
trace, the per-vertex bake's points and reduction, the writers, the sampler and the errors.
"""

from __future__ import annotations

from ..config import BakeSettings  # noqa: F401  (the trace's settings: samples, sampler, seed, ...)
from ..errors import AobakeError, BackendUnavailable, ConfigError, InputError, OutputError  # noqa: F401
from ..mesh import Mesh  # noqa: F401
from ..sampling import hash_uniform, hemisphere_directions  # noqa: F401  [pure]


def trace_vertices(mesh, settings):
    """Per-vertex RT bake of `mesh` as `aobake bake --per-vertex` does it: dual-cell points,
    Embree occlusion (aobake.trace), area-weighted reduction. Returns (F, B, stderr, rays)."""
    from ..trace import trace
    from ..vertexbake import reduce_to_vertices, vertex_points

    points, owner, weight = vertex_points(mesh)
    sums, stats = trace(mesh, points, settings)
    F, B, err = reduce_to_vertices(owner, weight, sums, len(mesh.vertices))
    return F, B, err, int(stats.rays)


def occlusion_scene(mesh):
    """The Embree adapter (aobake.trace.OcclusionScene) of a mesh."""
    from ..trace import OcclusionScene

    return OcclusionScene(mesh)


def first_hits(scene, origins, directions):
    """Primitive ids (-1: miss) and barycentric (u, v) of the first hits of rays (float32,
    recentred origins), through the adapter's Embree scene as aobake.preview does."""
    import numpy as np

    hit = scene.scene.run(origins.astype(np.float32), directions.astype(np.float32), output=1)
    return np.asarray(hit["primID"]), np.asarray(hit["u"]), np.asarray(hit["v"])


def write_glb(*args, **kwargs):
    from ..export import write_glb as _write_glb

    return _write_glb(*args, **kwargs)


def write_ply(*args, **kwargs):
    from ..vertexbake import write_ply as _write_ply

    return _write_ply(*args, **kwargs)


def write_manifest(path, data):
    from ..manifest import write_manifest as _write_manifest

    return _write_manifest(path, data)


def versions():
    from ..manifest import versions as _versions

    return _versions()


def write_png8(path, image):
    from ..images import write_png8 as _write_png8

    return _write_png8(path, image)


def aobake_version() -> str:
    from .. import __version__

    return __version__


def camera_rays(*args, **kwargs):
    from ..preview import camera_rays as _camera_rays

    return _camera_rays(*args, **kwargs)

