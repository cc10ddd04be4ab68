"""The unwrap's options: what decides an atlas, so all of it enters the atlas cache key."""

from __future__ import annotations

from dataclasses import dataclass

from ..config import BakeSettings

_DEFAULT = BakeSettings()  # the atlas_* settings' defaults are declared there, once


UNWRAP_EXTENT = 1024.0  # xatlas sees the mesh centred, its longest box side this long (see unwrap_frame)


@dataclass(frozen=True)
class UnwrapOptions:
    """xatlas chart and pack options that matter (defaults: BakeSettings' atlas_* settings, chosen
    by scripts/bench/bench_stages.py; conservative coverage of two charts must not meet in one texel, and
    charting cost is superlinear in mesh size, hence pieces).

    padding : texels between charts at the bake resolution
    piece_faces : faces per separately charted spatial piece (see xatlas_atlas)
    max_iterations : xatlas chart refinement iterations
    brute_force : xatlas brute-force packing (slower, tighter)
    texels_per_unit : 0 = fit the atlas to the resolution

    Meshes of at least `split_faces` faces take the split path (aobake.unwrap.split): cut into
    `split_groups` spatial groups, charted and packed by xatlas in worker processes, the packed
    groups laid out in one atlas. There xatlas charts pieces of `split_piece_faces` faces with
    `split_max_iterations` refinement iterations. Measured on the bunny subdivided twice (1.1 M
    faces, 2048², scripts/bench_unwrap.py --options): 2048 faces and no refinement take 0.48x
    the CPU time of 4096 and one iteration (the single run before) for 0.97x its texel density;
    1024 faces 0.42x for 0.93x, 512 faces 0.40x for 0.88x; one refinement iteration costs 1.4x
    for 1.005x (CPU seconds, two runs at load 13-17). Below `split_faces` the atlas is
    byte-identical to the one before the split path existed.
    """

    padding: int = _DEFAULT.atlas_padding
    piece_faces: int = _DEFAULT.atlas_piece_faces
    max_iterations: int = _DEFAULT.atlas_max_iterations
    brute_force: bool = _DEFAULT.atlas_brute_force
    texels_per_unit: float = 0.0
    split_faces: int = 262144
    split_groups: int = 4
    split_piece_faces: int = 2048
    split_max_iterations: int = 0

    @classmethod
    def from_settings(cls, settings: BakeSettings) -> UnwrapOptions:
        return cls(padding=settings.atlas_padding, piece_faces=settings.atlas_piece_faces,
                   max_iterations=settings.atlas_max_iterations, brute_force=settings.atlas_brute_force)
