"""bake_terrain(): density -> blocks (sampled, polygonised, density AO) -> welded mesh -> RT AO
-> comparison. Returns data; `aobake.terrain.write` writes the files."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from ._deps import NULL_PROGRESS, BakeSettings, ConfigError, InputError, Mesh, read_volume, trace_vertices
from .ao import DensityAOSettings, Pattern, density_ao
from .grid import Grid
from .limits import bounds_problem
from .polygonise import (
    MAX_BLOCK,
    MIN_BLOCK,
    BlockMesh,
    BlockVolume,
    Lattice,
    block_indices,
    lattice_of,
    polygonise_block,
    sample_block,
    weld,
)
from .scale import run_blocks

log = logging.getLogger("aobake")

AO_METHODS = ("rt", "density", "both")
MAX_CELLS = 1 << 12  # per axis


@dataclass(frozen=True)
class TerrainSettings:
    """What a terrain bake does; the density estimator's details in `density`.

    ao : 'rt' (Embree on the mesh, as `aobake bake --per-vertex`), 'density' (from the density,
        GPU Gems 3 ch. 1) or 'both' (and their comparison)
    samples : RT: rays per surface point (dual-cell points, about 6 per vertex); density: rays
        per vertex
    block : cells per block side (the lecture: 32)
    resolution : presets: cells along the bounds' longest side (a volume keeps its own lattice)
    seed : seeds both estimators; threads : RT trace threads (0 = all cores)
    """

    ao: str = "rt"
    samples: int = 64
    block: int = 32
    resolution: int = 96
    seed: int = 0
    threads: int = 0
    density: DensityAOSettings = field(default_factory=DensityAOSettings)

    def __post_init__(self):
        if self.ao not in AO_METHODS:
            raise ConfigError(f"ao must be one of {', '.join(AO_METHODS)}, got {self.ao!r}")
        for name, lo, hi in (("samples", 1, 1 << 16), ("block", MIN_BLOCK, MAX_BLOCK),
                             ("resolution", 2, MAX_CELLS), ("threads", 0, 4096)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
                raise ConfigError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 2**63:
            raise ConfigError(f"seed must be a non-negative integer, got {self.seed!r}")

    @property
    def density_settings(self) -> DensityAOSettings:
        """The density estimator's settings with this bake's ray count and seed."""
        return replace(self.density, rays=self.samples, seed=self.seed)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["density"] = self.density_settings.to_dict()
        return d


@dataclass(frozen=True)
class VertexAO:
    """One estimator's per-vertex result: F (V,) float32, unit B (V, 3) float32, its standard
    error (V,) or None, seconds, and what it cost (rays, density samples)."""

    method: str
    F: np.ndarray
    B: np.ndarray
    stderr: np.ndarray | None
    seconds: float
    work: dict


@dataclass(frozen=True)
class BlockResult:
    """What one block task returns: its surface and, with density AO, F and B per vertex."""

    index: tuple
    mesh: BlockMesh
    F: np.ndarray | None
    B: np.ndarray | None
    seconds: dict
    density_samples: int = 0  # read by the density AO (border vertices are baked by each of their blocks)


@dataclass(frozen=True)
class TerrainResult:
    mesh: Mesh  # the welded surface; normals are the density's (outward)
    keys: np.ndarray  # (V,) lattice keys of the vertices
    lattice: Lattice
    source: dict  # the density's description
    settings: TerrainSettings
    ao: dict  # method -> VertexAO
    comparison: dict | None  # with ao='both': density against RT
    counts: dict
    seconds: dict
    pattern: dict | None  # the density estimator's sample distances

    @property
    def primary(self) -> VertexAO:
        """The first estimator baked: RT when it was, else density (what the summary line leads with)."""
        return self.ao["rt"] if "rt" in self.ao else self.ao["density"]


def bake_block(density, lattice: Lattice, index, block: int, apron: int, ao: DensityAOSettings | None,
               pattern: Pattern | None, max_faces: int | None = None) -> BlockResult:
    """Sample, polygonise and (with `ao`) density-AO one block: a plain function of picklable
    arguments (a Dask task). A block of more than `max_faces` faces skips its density AO (the
    caller refuses the bake: see face_bound)."""
    t0 = time.perf_counter()
    volume = sample_block(density, lattice, index, block, apron)
    t1 = time.perf_counter()
    mesh = polygonise_block(volume, lattice, index, block, apron)
    t2 = time.perf_counter()
    F = B = None
    stats = {"samples": 0}
    over = max_faces is not None and len(mesh.faces) > max_faces
    if ao is not None and pattern is not None and len(mesh.keys) and not over:
        F, B = density_ao(mesh.positions, mesh.normals, mesh.keys, _reader(density, lattice, volume), pattern, ao,
                          stats)
    t3 = time.perf_counter()
    return BlockResult(tuple(int(i) for i in index), mesh, F, B,
                       {"sample": t1 - t0, "polygonise": t2 - t1, "density_ao": t3 - t2}, stats["samples"])


def _reader(density, lattice: Lattice, volume: BlockVolume):
    """The density AO's sample reader, returning distance estimates: near samples from the
    block's volume, far ones from the density function (without octaves finer than the samples'
    spacing); far samples beyond a sampled volume's box read +-inf (Grid.outside)."""

    outside = getattr(density, "outside", None)

    def read(points: np.ndarray, detail: float, near: bool) -> np.ndarray:
        if near:
            return volume.read(lattice, points)
        d = density.distance(points, detail)
        if outside is not None:  # beyond a sampled volume: rock or air, a hard decision
            d = np.where(outside(points), np.where(d > 0, np.inf, -np.inf), d)
        return d

    return read


def bake_terrain(density, settings: TerrainSettings | None = None, bounds=None, client=None,
                 progress=NULL_PROGRESS) -> TerrainResult:
    """Polygonise `density` in blocks and bake per-vertex F and B by `settings.ao`.

    density : any aobake.terrain.density object (rock where d > 0)
    bounds : (2, 3) box for function densities (default: the density's own); a volume keeps its
        own lattice
    client : a dask.distributed Client: blocks run as its tasks (RT runs here, on the welded mesh)
    progress : an aobake.progress.Progress: the local block loop reports a block at a time (with
        its rate and time left), as the density AO of a large surface takes minutes
    """
    settings = settings or TerrainSettings()
    if isinstance(density, Grid) and bounds is not None:
        raise ConfigError("a density volume is polygonised on its own lattice: its bounds come with it")
    if bounds is not None:
        problem = bounds_problem(np.asarray(bounds, dtype=np.float64).reshape(2, 3))
        if problem:
            raise ConfigError(f"bounds: {problem}")
    lattice = lattice_of(density, bounds, settings.resolution)
    if int(lattice.cells.max()) > MAX_CELLS:
        raise ConfigError(f"lattice of {lattice.cells.tolist()} cells exceeds {MAX_CELLS} per axis")
    want_density = settings.ao in ("density", "both")
    ao = settings.density_settings if want_density else None
    pattern = Pattern.make(ao, lattice.cell, lattice.diagonal) if ao is not None else None
    apron = ao.apron() if ao is not None else 1
    seconds = {}
    t = time.perf_counter()
    indices = block_indices(lattice, settings.block)
    bound = face_bound(lattice.cells)
    if isinstance(density, Grid):  # the volume's own samples, before any work
        cells = np.asarray(density.values.shape) - 1
        _check_faces(density, cells, crossing_cells(density.values), face_bound(cells), "at least", 0, 0)
    per_block = face_bound(np.full(3, settings.block))
    if client is None:
        blocks, faces = [], 0
        with progress.stage("terrain blocks", len(indices), "blocks"):
            for n, i in enumerate(indices, 1):  # checked before each block's density AO
                blocks.append(bake_block(density, lattice, i, settings.block, apron, ao, pattern,
                                         min(bound - faces, per_block)))
                faces += len(blocks[-1].mesh.faces)
                over = len(blocks[-1].mesh.faces) > per_block
                _check_faces(density, lattice.cells, faces if not over else bound + 1, bound, "", n, len(indices))
                progress.advance(1)
    else:
        blocks = run_blocks(client, bake_block, density, lattice, indices, settings.block, apron, ao, pattern)
        _check_faces(density, lattice.cells, sum(len(b.mesh.faces) for b in blocks), bound, "", len(indices),
                     len(indices))
    blocks.sort(key=lambda b: b.index)
    welded = weld([b.mesh for b in blocks], lattice.cell)
    seconds["blocks"] = time.perf_counter() - t
    if len(welded.faces) == 0:
        raise InputError(f"{density.describe().get('source', density.describe()['kind'])}: the density has no "
                         f"sign change on the lattice of {'x'.join(map(str, lattice.cells.tolist()))} cells of "
                         f"{lattice.cell:.3g} units: no surface within the bounds, or none larger than a cell")
    mesh = Mesh(welded.positions, welded.faces, welded.normals, None, (density.describe()["kind"],))
    results = {}
    if ao is not None:
        used = [b for b in blocks if len(b.mesh.faces)]
        F = np.concatenate([b.F for b in used])[welded.first]
        B = np.concatenate([b.B for b in used])[welded.first]
        block_ao = sum(b.seconds["density_ao"] for b in blocks)
        results["density"] = VertexAO("density", F, B, None, block_ao,
                                      {"rays": int(len(F)) * ao.rays,
                                       "density_samples": int(sum(b.density_samples for b in blocks))})
    if settings.ao in ("rt", "both"):
        t = time.perf_counter()
        rt = BakeSettings(samples=settings.samples, seed=settings.seed, threads=settings.threads, quiet=True)
        F, B, err, rays = trace_vertices(mesh, rt)
        results["rt"] = VertexAO("rt", F, B, err, time.perf_counter() - t, {"rays": rays})
        seconds["rt"] = results["rt"].seconds
    for stage in ("sample", "polygonise", "density_ao"):
        seconds[f"blocks_{stage}"] = sum(b.seconds[stage] for b in blocks)
    comparison = compare_vertex_ao(results["rt"], results["density"]) if settings.ao == "both" else None
    counts = {"vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces)), "blocks": len(blocks),
              "blocks_with_surface": sum(1 for b in blocks if len(b.mesh.faces)),
              "lattice_samples": int(np.prod(lattice.shape))}
    return TerrainResult(mesh, welded.keys, lattice, density.describe(), settings, results, comparison, counts,
                         seconds, pattern.describe() if pattern is not None else None)


SHEETS = 16  # a surface folded more often than this across the lattice is noise at the cell scale


def face_bound(cells) -> int:
    """Faces of SHEETS surfaces spanning a lattice of (3,) `cells` (two triangles per cell of its
    largest face). A checkerboard volume made 2 M faces (8 per cell) and 400 s of density AO."""
    c = [int(x) for x in cells]
    return 2 * SHEETS * max(c[0] * c[1], c[1] * c[2], c[0] * c[2])


def crossing_cells(values: np.ndarray) -> int:
    """Cells of a sampled (nx, ny, nz) volume whose 8 corners are not all rock or all air: each
    gives marching cubes at least one triangle."""
    rock = values > 0
    corners = [rock[i:rock.shape[0] - 1 + i, j:rock.shape[1] - 1 + j, k:rock.shape[2] - 1 + k]
               for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    return int((np.logical_or.reduce(corners) & ~np.logical_and.reduce(corners)).sum())


def _check_faces(density, cells, faces: int, bound: int, qualifier: str, done: int, total: int) -> None:
    """ConfigError when `faces` exceed `bound` (see face_bound), before more work is done."""
    if faces <= bound:
        return
    counted = f"has {qualifier} {faces} faces" if qualifier else f"passes {bound} faces by block {done} of {total}"
    raise ConfigError(f"{density.describe().get('source', density.describe()['kind'])}: the surface {counted}, "
                      f"more than {SHEETS} sheets across the {'x'.join(str(int(c)) for c in cells)} lattice: the "
                      "density changes sign at the cell scale (noise, a checkerboard); smooth it or sample it coarser")


def compare_vertex_ao(reference: VertexAO, other: VertexAO) -> dict:
    """`other` against `reference` over vertices: F MAE, RMS, p99, max, bias (mean of
    other - reference); B angle (mean, median, p95, degrees) where both F > 0.05; seconds."""
    diff = other.F.astype(np.float64) - reference.F.astype(np.float64)
    a = np.abs(diff)
    both = (reference.F > 0.05) & (other.F > 0.05)
    cos = np.clip(np.einsum("vd,vd->v", reference.B[both].astype(np.float64), other.B[both].astype(np.float64)),
                  -1.0, 1.0)
    angle = np.degrees(np.arccos(cos))
    stats: dict = {"F_mae": float(a.mean()), "F_rmse": float(np.sqrt((diff**2).mean())),
                   "F_p99": float(np.quantile(a, 0.99)), "F_max": float(a.max()), "F_bias": float(diff.mean())}
    if angle.size:
        stats.update(B_angle_mean_deg=float(angle.mean()), B_angle_median_deg=float(np.median(angle)),
                     B_angle_p95_deg=float(np.quantile(angle, 0.95)))
    stats.update(reference=reference.method, other=other.method, vertices=int(len(diff)),
                 seconds={reference.method: round(reference.seconds, 4), other.method: round(other.seconds, 4)},
                 speedup=(reference.seconds / other.seconds) if other.seconds > 0 else None)
    return stats


def format_comparison(c: dict) -> str:
    """One table of the comparison, for the CLI."""
    rows = [("F MAE", f"{c['F_mae']:.4f}"), ("F p99", f"{c['F_p99']:.4f}"), ("F max", f"{c['F_max']:.4f}"),
            ("F bias", f"{c['F_bias']:+.4f}")]
    if "B_angle_median_deg" in c:
        rows.append(("B median angle", f"{c['B_angle_median_deg']:.2f} deg"))
    for method, s in c["seconds"].items():
        rows.append((f"{method} seconds", f"{s:.2f}"))
    width = max(len(k) for k, _ in rows)
    head = f"{c['other']} against {c['reference']} over {c['vertices']} vertices"
    return "\n".join([head] + [f"  {k:<{width}}  {v}" for k, v in rows])


# --- inputs -------------------------------------------------------------------------------------

def parse_bounds(text: str) -> np.ndarray:
    """'x0,y0,z0,x1,y1,z1' -> (2, 3) float64; ConfigError naming what is wrong."""
    try:
        values = [float(v) for v in str(text).split(",")]
    except ValueError:
        raise ConfigError(f"--bounds {text!r}: expected six numbers x0,y0,z0,x1,y1,z1") from None
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"--bounds {text!r}: expected six finite numbers x0,y0,z0,x1,y1,z1")
    b = np.array(values).reshape(2, 3)
    if not np.all(b[1] > b[0]):
        raise ConfigError(f"--bounds {text!r}: need x1 > x0, y1 > y0 and z1 > z0")
    problem = bounds_problem(b)
    if problem:
        raise ConfigError(f"--bounds {text!r}: {problem}")
    return b


def load_volume(path: str, bounds) -> Grid:
    """A density volume from a .npy file (exchange.volume.read_volume): a 3-D array indexed
    [i, j, k] = (x, y, z), rock where positive, its first and last samples on the bounds' faces."""
    return Grid.from_array(read_volume(path), bounds, source=path)
