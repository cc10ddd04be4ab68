"""PLY surfaces stored as triangle strips (`element tristrips`, as Stanford's igea.ply): trimesh
reads them as a point cloud, and the bake said "no triangles in file" (issue 26)."""

import numpy as np

from aobake.exchange.meshfile import read_mesh
from aobake.scenes import quad


def grid_as_strips(n: int) -> tuple[np.ndarray, list]:
    """An n x n quad grid as one strip per row, rows joined by -1: vertices (V, 3), strip lists."""
    v, _, _ = quad([0, 0, 0], [1, 0, 0], [0, 1, 0], n)
    strips = []
    for row in range(n):
        run = []
        for col in range(n + 1):
            run += [(row + 1) * (n + 1) + col, row * (n + 1) + col]
        strips.append(run)
    return v, strips


def write_ply(path, v, strips):
    flat = sum(([*s, -1] for s in strips), [])[:-1]
    lines = ["ply", "format ascii 1.0", f"element vertex {len(v)}", "property float x", "property float y",
             "property float z", "element tristrips 1", "property list int int vertex_indices", "end_header"]
    lines += [" ".join(map(str, p)) for p in v] + [" ".join(map(str, [len(flat), *flat]))]
    path.write_text("\n".join(lines) + "\n")


def test_tristrips_are_triangles_of_one_winding(tmp_path):
    v, strips = grid_as_strips(4)
    path = tmp_path / "grid.ply"
    write_ply(path, v, strips)
    mesh = read_mesh([path])
    assert len(mesh.faces) == 2 * 4 * 4  # every quad of the grid, twice two triangles
    area = np.linalg.norm(np.cross(*(mesh.vertices[mesh.faces][:, 1:] - mesh.vertices[mesh.faces][:, :1]
                                     ).transpose(1, 0, 2)), axis=1).sum() / 2
    assert np.isclose(area, 1.0)
    assert np.allclose(mesh.face_normals(), [0, 0, 1])  # the strips' winding, kept on odd triangles
