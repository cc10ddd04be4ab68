"""Scenes with hand-made UVs (mirrored, stacked, on UDIM tiles): floors of quads with the UVs a
test chooses, and plates that occlude them at known heights."""

from __future__ import annotations

import numpy as np

from aobake.mesh import from_arrays


def quad_part(x0, x1, z, up, uv_of):
    """A unit-high quad x in [x0, x1], y in [0, 1] at height z, facing +z (up) or -z, with uv_of(x, y)."""
    corners = np.array([[x0, 0, z], [x1, 0, z], [x1, 1, z], [x0, 1, z]], float)
    faces = [[0, 1, 2], [0, 2, 3]] if up else [[0, 2, 1], [0, 3, 2]]
    uv = np.array([uv_of(x, y) for x, y, _ in corners])
    return corners, np.array(faces), uv


def plate(z, half=1000.0):
    """A huge plate at height z facing down, all its UVs at one point: no UV area, not baked."""
    corners = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return corners, np.array([[0, 2, 1], [0, 3, 2]]), np.zeros((4, 2))


def assemble(parts):
    vertices, faces, uvs, offset = [], [], [], 0
    for v, f, t in parts:
        vertices.append(v)
        faces.append(f + offset)
        uvs.append(t)
        offset += len(v)
    vertices = np.concatenate(vertices)
    faces = np.concatenate(faces)
    normals = np.zeros_like(vertices)
    for f in faces:  # flat parts: every corner takes its face's normal
        n = np.cross(vertices[f[1]] - vertices[f[0]], vertices[f[2]] - vertices[f[0]])
        normals[f] = n / np.linalg.norm(n)
    return from_arrays(vertices, faces, normals, np.concatenate(uvs))
