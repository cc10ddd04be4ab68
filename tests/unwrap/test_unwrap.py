"""The split unwrap (aobake.unwrap.split): deterministic, charts apart, every face in a texel,
one texel density across groups, and keyed by its options.

A small sphere takes the split path by lowering split_faces, so the checks run in seconds; the
bunny subdivided twice is scripts/bench_unwrap.py's (its timing is a benchmark, not a test).
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from aobake.atlas import uv_double_areas
from aobake.errors import BackendError
from aobake.mesh import from_arrays
from aobake.raster import _candidate_chunks, _pixel_coords
from aobake.scenes import icosphere
from aobake.unwrap import UnwrapOptions, atlas_key, flat_faces, run_in_children, xatlas_atlas
from aobake.unwrap.split import area_groups, face_areas, layout

SPLIT = UnwrapOptions(split_faces=1024, split_piece_faces=256)  # 5120 faces: four groups of 1280
RES = 256


@pytest.fixture(scope="module")
def sphere():
    return from_arrays(*icosphere([0.3, -2, 5], 1.7, subdivisions=4), name="sphere")


@pytest.fixture(scope="module")
def atlas(sphere):
    return xatlas_atlas(sphere, RES, options=SPLIT)


def chart_ids(atlas) -> np.ndarray:
    """(F,) chart of each face: faces sharing an atlas vertex are one chart (xatlas splits
    vertices at every chart border)."""
    f = atlas.faces
    n = len(atlas.uv)
    rows = np.repeat(np.arange(len(f)), 3)
    graph = coo_matrix((np.ones(len(rows)), (rows, len(f) + f.ravel())), shape=(len(f) + n, len(f) + n))
    return connected_components(graph, directed=False)[1][: len(f)]


def conservative_pairs(atlas, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """(face, pixel) of every texel each face touches (aobake.raster's conservative test)."""
    faces, pixels = [], []
    for face, pixel, *_ in _candidate_chunks(_pixel_coords(atlas.uv, resolution), atlas.faces, resolution, True):
        faces.append(face)
        pixels.append(pixel)
    return np.concatenate(faces), np.concatenate(pixels)


def test_split_path_is_taken_and_maps_every_face(sphere, atlas):
    assert atlas.stats["groups"] == 4
    assert np.array_equal(atlas.vmapping[atlas.faces], sphere.faces)
    assert atlas.uv.min() >= 0 and atlas.uv.max() <= 1


def test_split_atlas_is_deterministic_whatever_runs_it(sphere, atlas):
    """Same bytes twice from two worker processes, and from this process alone (a thread other
    than the main one cannot fork, so there the groups run one after the other, in order)."""
    again = xatlas_atlas(sphere, RES, options=SPLIT)
    alone = []
    t = threading.Thread(target=lambda: alone.append(xatlas_atlas(sphere, RES, options=SPLIT)))
    t.start()
    t.join()
    for other in (again, alone[0]):
        for a, b in ((atlas.vmapping, other.vmapping), (atlas.faces, other.faces), (atlas.uv, other.uv)):
            assert a.dtype == b.dtype and a.tobytes() == b.tobytes()


def test_no_texel_is_touched_by_two_charts(atlas):
    """Conservative coverage (every texel a triangle touches) of two charts never meets, also
    across groups laid out side by side."""
    charts = chart_ids(atlas)
    assert charts.max() + 1 >= atlas.stats["groups"]
    face, pixel = conservative_pairs(atlas, RES)
    pairs = np.unique(np.column_stack([pixel, charts[face]]), axis=0)
    assert len(np.unique(pairs[:, 0])) == len(pairs)


def test_every_face_has_area_and_a_texel(sphere, atlas):
    assert len(flat_faces(atlas)) == 0
    face, _ = conservative_pairs(atlas, RES)
    assert np.array_equal(np.unique(face), np.arange(len(sphere.faces)))


def test_one_texel_density_across_groups(sphere, atlas):
    """Every group is packed at the same texels per unit: the groups' UV area per surface area
    agrees up to xatlas's per-chart rounding of extents to whole texels (a chart e texels wide is
    stretched by at most 1/e per axis; the sphere's charts are over 10 texels wide)."""
    groups = area_groups(sphere.vertices[sphere.faces].mean(1), face_areas(sphere), SPLIT.split_groups)
    uv_area = uv_double_areas(atlas.uv, atlas.faces) / 2
    density = np.array([np.sqrt(uv_area[g].sum() / face_areas(sphere)[g].sum()) for g in groups])
    assert density.max() / density.min() < 1.1


def test_groups_have_equal_area_and_cover_the_mesh_once(sphere):
    areas = face_areas(sphere)
    groups = area_groups(sphere.vertices[sphere.faces].mean(1), areas, 4)
    assert np.array_equal(np.sort(np.concatenate(groups)), np.arange(len(sphere.faces)))
    share = np.array([areas[g].sum() for g in groups]) / areas.sum()
    assert np.all(np.abs(share - 0.25) < 2 * areas.max() / areas.sum())  # a cut falls within one face


def test_layout_keeps_rectangles_apart_in_the_smallest_square():
    sizes = [(4, 4), (10, 10), (10, 10), (10, 10)]
    offsets, side = layout(sizes, 3)
    boxes = [(x, y, x + w, y + h) for (x, y), (w, h) in zip(offsets, sizes)]
    for i, a in enumerate(boxes):
        assert a[2] <= side and a[3] <= side
        for b in boxes[i + 1:]:
            assert a[2] + 3 <= b[0] or b[2] + 3 <= a[0] or a[3] + 3 <= b[1] or b[3] + 3 <= a[1]
    assert side == 23  # two rows of two: 10 + 3 + 10 both ways, the small square beside a large one


def test_split_options_key_only_the_meshes_that_take_the_split_path(sphere):
    small = UnwrapOptions()  # 5120 faces < split_faces: today's path
    assert atlas_key(sphere, RES, small) == atlas_key(sphere, RES, UnwrapOptions(split_piece_faces=77))
    assert atlas_key(sphere, RES, SPLIT) != atlas_key(sphere, RES, UnwrapOptions(split_faces=1024))
    assert atlas_key(sphere, RES, SPLIT) != atlas_key(sphere, RES, small)


def _square_or_fail(x):
    if x == 3:
        raise ValueError("three")
    return x * x


def _die(x):
    import os

    os._exit(7)


class _Flag:
    """Writes `path` when destroyed: whether a destructor ran."""

    def __init__(self, path):
        self.path = path

    def __del__(self):
        with open(self.path, "w") as f:
            f.write("destroyed")


def _kept(path):
    from aobake.unwrap.child import keep_until_exit

    keep_until_exit(_Flag(path))
    return 1


def test_a_child_never_runs_the_destructor_of_what_it_keeps(tmp_path):
    """xatlas's Atlas can hang in its destructor (unwrap.child.keep_until_exit): a forked child
    keeps it and exits without destroying it, and so sends its result; in this process the
    object is destroyed as usual."""
    in_child, here = tmp_path / "child", tmp_path / "here"
    assert run_in_children(_kept, [(str(in_child),)], 1) == [1]
    assert not in_child.exists()
    assert _kept(str(here)) == 1 and here.read_text() == "destroyed"


def test_children_return_results_in_task_order_and_raise_errors():
    assert run_in_children(_square_or_fail, [(i,) for i in (5, 1, 4, 2)], 2) == [25, 1, 16, 4]
    with pytest.raises(ValueError, match="three"):
        run_in_children(_square_or_fail, [(1,), (3,), (2,)], 2)
    with pytest.raises(BackendError, match="exit code 7"):
        run_in_children(_die, [(1,), (2,)], 2, what="test")
