"""BakeSettings: every knob of `bake`, `bake-anim`, `demo` and `batch`, each declared once, and
the rules between them (BAKE_RULES), checked on construction."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

from ..errors import Field
from .declare import Real, Rule, Spec, check_settings, declared, setting
from .density import entry_problem

WEIGHTINGS = ("cosine", "uniform")


SAMPLERS = ("auto", "lattice", "sobol", "stratified", "random")


UV_MODES = ("auto", "keep", "xatlas")


TEXTURE_SETS = ("auto", "material", "single")


METHODS = ("rt", "gl", "both")


ACCUMS = ("float32", "float16")


STOPPING_RULES = ("qmc", "binomial")


ERROR_METRICS = ("rmse", "p99")  # aobake.adaptive.ERROR_METRICS


BENT_SPACES = ("object", "tangent", "both")


NORMAL_CONVENTIONS = ("opengl", "directx")  # aobake.tangent.bent.CONVENTIONS


PRESETS = ("none", "gltf", "unreal", "godot", "unity-hdrp")  # aobake.exchange.engines.PRESETS


SELF_OCCLUSION = ("all", "same-mesh")


FALLOFFS = ("none", "linear", "smooth")


MAX_RESOLUTION = 16384


MAX_SAMPLES = 1 << 16
ADAPTIVE_MAX_SAMPLES = 4096  # --samples with --target-error on the command line, unless given


# scene units beyond which a distance cannot be traced: Embree works in float32 (3.4e38 at most,
# and squares of lengths), and scenes are guaranteed from 1e-30 to 1e30 across
MAX_DISTANCE = 1e30


CAGE = Real(0, MAX_DISTANCE, noun="a distance")  # the projection's cage offsets


# Option groups, in the order `--help` lists them: what a user needs first comes first.
GROUPS = ("essentials", "projection", "scene", "sampling", "atlas", "gl", "output", "engine", "speed")


@dataclass(frozen=True)
class BakeSettings:
    """Everything that decides a bake's result (and a few things that only decide its speed).

    Each field is declared once, with its default, kind, range, help text and group: the
    command-line options of `bake`, `bake-anim` and `demo`, the TOML keys and the value checks
    are made from these declarations (`specs()`), the rules between them from BAKE_RULES.
    """

    resolution: int = setting(1024, "Output maps are RESOLUTION x RESOLUTION texels.", "essentials",
                              lo=1, hi=MAX_RESOLUTION, short="-r")
    samples: int = setting(256, "Rays per surface point (per sub-texel point with --supersample).", "essentials",
                           lo=1, hi=MAX_SAMPLES, short="-s")
    weighting: str = setting("cosine", "cosine: F is the cosine-weighted unoccluded fraction (as Cycles bakes AO); "
                             "uniform: the plain fraction of the hemisphere.", "essentials", choices=WEIGHTINGS)
    max_distance: float = setting(math.inf, "Occluders farther than this (scene units) are ignored.",
                                  "essentials", shown_default="unlimited",
                                  range=Real(0, math.inf, lo_open=True, words="a positive number (or inf)"))
    sampler: str = setting("auto", "Hemisphere point set. auto: lattice for a fixed --samples, sobol for "
                           "--target-error. lattice: a rank-1 lattice of exactly --samples points per texel, "
                           "9-27% lower F RMSE than sobol at 32-512 rays (docs: benchmarks); sobol: nested "
                           "prefixes, which adaptive rounds extend.", "sampling", choices=SAMPLERS)
    seed: int = setting(0, "Same seed, same maps, bit for bit.", "sampling", lo=0, hi=2**63 - 1)
    padding: int = setting(16, "Texels of gutter fill around each chart (0 = none).", "essentials", lo=0, hi=4096)
    supersample: int = setting(1, "K: average K x K points per texel (anti-aliasing of F).", "sampling",
                               lo=1, hi=16)
    uv: str = setting("auto", "auto: keep the mesh's UVs when they do not overlap (UVs outside [0,1] are wrapped "
                      "as a REPEAT sampler reads them), else unwrap; keep: the mesh's UVs, texels that several "
                      "faces cover baked by the mean of their points (faces without UV area are named, not "
                      "baked; a bake's NAME.obj re-bakes onto the same texels); xatlas: always unwrap.",
                      "essentials", choices=UV_MODES)
    texture_sets: str = setting("auto", "glTF and OBJ inputs: material: one set of maps per material on its own UVs "
                                "(NAME_MATERIAL_F.png, ...), each at its --texel-density's size up to -r; single: "
                                "one set for the whole asset; auto: material when the materials' UV spaces overlap "
                                "each other and each material's own UVs are bakeable, else single.", "essentials",
                                choices=TEXTURE_SETS)
    texel_density: tuple = setting((), "Texels per scene unit of surface: D for the asset, NAME=D for the meshes "
                                   "(texture sets: materials) whose name matches NAME (a shell pattern); "
                                   "repeatable. Texture sets, and an unwrapped atlas, get the smallest of -r halved "
                                   "that reaches it; an unwrap gives each mesh its share by it.", "atlas",
                                   multiple=True, metavar="[NAME=]D", shown_default="none")
    strict_uv: bool = setting(False, "With --uv keep: refuse UVs that overlap or leave [0,1] instead of baking "
                              "shared texels by their faces' mean and wrapping as REPEAT.", "essentials")
    uv_set: int = setting(0, "glTF inputs: bake onto TEXCOORD_N of the file (occlusionTexture.texCoord names it); "
                          "when it is missing, overlaps or leaves [0,1], --uv auto writes its atlas as a new set.",
                          "essentials", lo=0, hi=31, metavar="N")
    threads: int = setting(0, "Trace threads, 0 = all cores. Never changes the result.", "speed",
                           lo=0, hi=4096, short="-j", speed_only=True)
    method: str = setting("rt", "rt: Embree ray tracing; gl: shadow maps from many directional lights, "
                          "accumulated in float32 (GPU or Mesa llvmpipe); both: each, plus NAME_gl_* and a "
                          "comparison.", "essentials", choices=METHODS,
                          choices_by_command=(("bake-anim", ("rt", "gl")),),
                          help_by_command=(("bake-anim", "rt: Embree ray tracing; gl: shadow maps from many "
                                                         "directional lights, accumulated in float32 (GPU or Mesa "
                                                         "llvmpipe)."),))
    lights: int = setting(512, "GL bake: directional lights (spherical Fibonacci set, rotated by --seed).", "gl",
                          lo=1, hi=1 << 16)
    shadow_resolution: int = setting(2048, "GL bake: depth-map size per light.", "gl", lo=16, hi=MAX_RESOLUTION)
    accum: str = setting("float32", "GL bake: accumulation target precision (float16 only to show its drift).",
                         "gl", choices=ACCUMS)
    pcf: int = setting(0, "GL bake: percentage-closer filtering radius in shadow-map texels (0 = off).", "gl",
                       lo=0, hi=8)
    atlas_padding: int = setting(2, "xatlas: texels between charts at the bake resolution.", "atlas", lo=0, hi=64)
    atlas_piece_faces: int = setting(4096, "xatlas: large meshes are charted in spatial pieces of about this many "
                                     "faces (charting time grows faster than the face count).", "atlas",
                                     lo=64, hi=1 << 31)
    atlas_max_iterations: int = setting(1, "xatlas: chart refinement iterations.", "atlas", lo=1, hi=100)
    atlas_brute_force: bool = setting(False, "xatlas: brute-force packing (slower, tighter).", "atlas")
    cache_dir: str | None = setting(None, "Atlas cache folder (atlases, and --denoise's filter designs).", "speed",
                                    speed_only=True, kind="folder",
                                    shown_default="$AOBAKE_CACHE, else $XDG_CACHE_HOME/aobake, else ~/.cache/aobake")
    use_cache: bool = setting(True, "Neither read nor write the atlas cache.", "speed", invert="--no-cache",
                              speed_only=True)
    bent_normal: bool = setting(True, "Skip B: NAME_ao.exr's RGB holds the shading normal (saves the direction "
                                "sums).", "output", invert="--no-bent-normal")
    per_vertex: bool = setting(False, "Store F and B per vertex (NAME.glb COLOR_0 and _BENT_NORMAL, NAME.ply) "
                               "instead of maps: enough for well-tessellated meshes, no atlas.", "output",
                               commands=("bake",))
    bent_space: str = setting("object", "object: B in object space (NAME_B.png); tangent: B in the MikkTSpace "
                              "frame of NAME.glb's TANGENT (NAME_Bt.exr, NAME_Bt.png) instead; both: all three. "
                              "NAME_ao.exr always holds the object-space B.", "engine", choices=BENT_SPACES)
    normal_convention: str = setting("opengl", "Tangent-space maps: opengl (Y+, glTF, Blender, Godot, Unity) or "
                                     "directx (green flipped, Unreal).", "engine", choices=NORMAL_CONVENTIONS)
    preset: str = setting("none", "Also write the files an engine's material slots take, named for their slots, in "
                          "its conventions (docs: the engines guide).", "engine", choices=PRESETS,
                          commands=("bake", "demo"))
    pack_into: str | None = setting(None, "Write F into the AO channel of a copy of this existing ORM / "
                                    "metal-rough texture (R; G of a Unity HDRP mask map), keeping the other "
                                    "channels: NAME_ORM.png (or the preset's name). Needs the mesh's own UVs. "
                                    "'orm': a glTF input's own metallicRoughness texture, per material, F in R "
                                    "(NAME_ORM_*.png, wired into NAME.glb).",
                                    "engine", commands=("bake",), shown_default="none")
    target_error: float | None = setting(None, "Adaptive sampling: trace until F's error over the bake, in "
                                         "--error-metric, is about this (against a reference: 0.8-1.25x); "
                                         "--samples is then the most any point gets (4096 unless given).", "sampling",
                                         shown_default="off, fixed --samples", range=Real(0, 1, True, True))
    target_metric: str = setting("rmse", "What --target-error bounds: rmse, the root-mean-square error of F over "
                                 "the points; p99, the 99th percentile of |error| (what a viewer sees as noise).",
                                 "sampling", choices=ERROR_METRICS, flag="--error-metric",
                                 commands=("bake", "demo"))  # bake-anim's --error-metric is its keyframe check's
    stopping: str = setting("qmc", "Adaptive sampling's error estimate: qmc, each point's nested Sobol difference "
                            "F(n) - F(n/2) pooled over 7 x 7 texels and calibrated, after a --min-samples pilot "
                            "one round to each point's planned count (other samplers use binomial); binomial, "
                            "sqrt(p(1-p)/n) in doubling rounds, which overstates Sobol's error several times.",
                            "sampling", choices=STOPPING_RULES)
    denoise: bool = setting(False, "Denoise F, B and the stderr map over the surface (neighbours found in 3-D on the "
                            "same part of the mesh; never the gutter or another part); NAME_stderr.exr then holds "
                            "the denoised error estimate. Its own 'denoise' stage: the first bake of an atlas builds "
                            "the filter (on the bunny at 256², about the trace time of 150 rays per texel) and keeps "
                            "it in the atlas cache (about 2 kB a texel, up to 256 MiB); later bakes of that atlas "
                            "filter in a few sparse products (about 10 rays' time). It reaches fixed 256-ray error "
                            "at about 93 rays at 256², 71 at 512².", "sampling")
    min_samples: int = setting(32, "Adaptive sampling: the pilot, rays every point gets before it may stop.",
                               "sampling",
                               lo=1, hi=MAX_SAMPLES)
    sources: tuple = setting((), "High-to-low: bake the AO of this detailed source mesh into the atlas of the "
                             "target MESH (rays from the cage along the target's smooth normal); repeatable.",
                             "projection", flag="--from", multiple=True, metavar="HIGH", commands=("bake",), key="from",
                             kind="paths",
                             shown_default="none: MESH bakes itself")
    from_rule: str | None = setting(None, "High-to-low by name: each target NAME_low.* bakes from NAME_high.* beside "
                                    "it (the rule LOW:HIGH, e.g. _low:_high).", "projection", metavar="LOW:HIGH",
                                    kind="rule",
                                    commands=("bake",), shown_default="none")
    cage_distance: float | None = setting(None, "Projection rays start D above the target and reach D below it.",
                                          "projection", range=CAGE, metavar="D", commands=("bake",),
                                          shown_default="1% of the target's bounding-box diagonal")
    cage_front: float | None = setting(None, "Projection rays start this far above the target (with --cage-back).",
                                       "projection", range=CAGE, metavar="D1", commands=("bake",),
                                       shown_default="--cage-distance")
    cage_back: float | None = setting(None, "Projection rays reach this far below the target.", "projection",
                                      range=CAGE, metavar="D2", commands=("bake",),
                                      shown_default="--cage-distance; with --cage, the cage's offset")
    cage: str | None = setting(None, "A cage mesh (the target's faces in the same order, vertices pushed out): "
                               "rays run from it through the target.", "projection", metavar="CAGE_MESH",
                               commands=("bake",), shown_default="none")
    low_occludes: bool = setting(False, "The target occludes the source's points too (by default only the source "
                                 "does).", "projection", commands=("bake",))
    occluders: tuple = setting((), "A mesh that occludes but is not baked (no texels, charts or output faces); "
                               "repeatable.", "scene", flag="--occluder", multiple=True, metavar="MESH",
                               shown_default="none")
    ground_plane: bool = setting(False, "An infinite solid ground below y = the lowest y of the baked meshes: it "
                                 "occludes from below.", "scene")
    ground_height: float | None = setting(None, "The ground's height y (implies --ground-plane).", "scene",
                                          range=Real(-MAX_DISTANCE, MAX_DISTANCE, noun="a height"),
                                          shown_default="the lowest y of the baked meshes")
    ignore_backfaces: bool = setting(False, "A ray that meets a triangle from its back side passes through it "
                                     "(floating and interpenetrating parts).", "scene")
    self_occlusion: str = setting("all", "same-mesh: each input mesh (a file, or a glTF mesh node) is occluded only "
                                  "by itself and the occluders.", "scene", choices=SELF_OCCLUSION)
    same_mesh_suffixes: tuple = setting((), "same-mesh: meshes whose names agree without this suffix (e.g. _low, "
                                        "_high) are one mesh, and an occluder so named occludes only it; "
                                        "repeatable.", "scene", flag="--same-mesh-suffix", multiple=True,
                                        metavar="SUFFIX", shown_default="none")
    falloff: str = setting("none", "Weight of an occluder at distance t < --max-distance D: none 1, linear "
                           "1 - t/D, smooth 1 - (3s^2 - 2s^3) with s = t/D.", "scene", choices=FALLOFFS)
    spread_angle: float = setting(180.0, "Full opening in degrees of the cone of directions about the normal "
                                  "(180 = the hemisphere).", "scene", metavar="DEG",
                                  range=Real(0, 180, lo_open=True, noun="a number of degrees"))
    quiet: bool = setting(False, "No progress or info messages.", "speed", short="-q", speed_only=True,
                          in_config=False)
    name: str | None = setting(None, "Output name prefix.", "output", shown_default="the first mesh's stem",
                               in_config=False, kind="name",
                               shown_by_command=(("demo", "demo"), ("bake-anim", "the input's stem")))

    def __post_init__(self) -> None:
        check_settings(self, BAKE_RULES, before=BAKE_RULES_FIRST)

    @property
    def point_set(self) -> str:
        """The sampler the tracer uses: sampler, with 'auto' resolved (trace_sampler)."""
        return trace_sampler(self.sampler, self.target_error)

    @property
    def projects(self) -> bool:
        """Whether this is a high-to-low bake (--from or --from-rule)."""
        return bool(self.sources) or self.from_rule is not None

    @property
    def wants_ground(self) -> bool:
        """The ground plane is on: ground_plane, or a ground_height (which implies it)."""
        return self.ground_plane or self.ground_height is not None

    @property
    def scene_controls(self) -> bool:
        """Whether any control of the occluding scene (aobake.occlusion.occluders) differs from the default."""
        return (bool(self.occluders) or self.wants_ground or self.ignore_backfaces
                or self.self_occlusion != "all" or self.falloff != "none" or self.spread_angle != 180.0)

    def result_dict(self) -> dict:
        """The settings that decide the result (for build keys): speed-only ones left out."""
        return {k: v for k, v in self.to_dict().items() if k not in SPEED_ONLY}

    def replace(self, **changes) -> BakeSettings:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """Plain-JSON form for the manifest (inf written as null)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        if math.isinf(d["max_distance"]):
            d["max_distance"] = None
        for key in ("sources", "occluders", "same_mesh_suffixes", "texel_density"):
            d[key] = list(d[key])
        return d


def trace_sampler(sampler: str, target_error: float | None) -> str:
    """The point set a bake traces: 'auto' is a lattice (aobake.lattice) for a fixed count of
    samples and Sobol for adaptive sampling (a lattice has no points past its n to add)."""
    if sampler != "auto":
        return sampler
    return "sobol" if target_error is not None else "lattice"


def specs() -> dict[str, Spec]:
    """Every bake setting's declaration, in field order: {field name: Spec}."""
    return declared(BakeSettings)


BYTES_PER_FINE_TEXEL = 160  # raster best-candidate arrays + texel attributes + maps, measured order


def estimated_bytes(resolution: int, supersample: int = 1) -> int:
    """Memory a bake of this size needs, roughly, before tracing (which is chunked)."""
    return (resolution * supersample) ** 2 * BYTES_PER_FINE_TEXEL


def _too_big(s: BakeSettings) -> bool:
    res = s.resolution
    return isinstance(res, int) and not isinstance(res, bool) and res > MAX_RESOLUTION


def _memory(s: BakeSettings) -> tuple:
    need = estimated_bytes(s.resolution, s.supersample if isinstance(s.supersample, int) else 1)
    return (Field("resolution"), f" {s.resolution} would need about {need / 2**30:,.0f} GiB of memory; ",
            Field("resolution"), f" must be an integer in [1, {MAX_RESOLUTION}]")


BAKE_RULES_FIRST = (Rule(_too_big, _memory),)  # a clearer message than the range check's


def _gl(s: BakeSettings) -> bool:
    return s.method in ("gl", "both")


def _engine(s: BakeSettings) -> bool:
    return s.bent_space != "object" or s.preset != "none"


_CAGE_FIELDS = ("cage_distance", "cage_front", "cage_back", "cage")


def _shaping(s: BakeSettings) -> list:
    """The projection settings given (in declaration order)."""
    return [k for k in _CAGE_FIELDS if getattr(s, k) is not None] + (["low_occludes"] if s.low_occludes else [])


def _unsupported_by_gl(field_text: Callable[[BakeSettings], tuple], reason: str):
    return lambda s: (*field_text(s), " is not supported by --method gl/both: ", reason,
                      " (the GL bake supports occluders and the ground plane); use --method rt")


# The rules between bake settings, in the order they are checked: (broken, message).
BAKE_RULES = (
    Rule(lambda s: _gl(s) and not math.isinf(s.max_distance),
         lambda s: (Field("max_distance"), " is not supported by --method gl/both: a shadow map stores only the "
                    "first surface towards each light, so occluders beyond a distance cannot be dropped")),
    Rule(lambda s: (_engine(s) or s.pack_into is not None) and s.per_vertex,
         lambda s: ("--bent-space tangent/both, --preset and --pack-into need a texture atlas, not --per-vertex",)),
    Rule(lambda s: _engine(s) and not s.bent_normal,
         lambda s: ("--bent-space tangent/both and --preset write the bent normal: drop --no-bent-normal",)),
    Rule(lambda s: s.preset != "none" and s.weighting != "cosine",
         lambda s: (f"--preset {s.preset} needs --weighting cosine: engines take F and B as the cosine-weighted "
                    "estimate (their occlusion cone comes from F about B)",)),
    Rule(lambda s: s.from_rule is not None and bool(s.sources),
         lambda s: ("give --from HIGH or --from-rule LOW:HIGH, not both",)),
    Rule(lambda s: not s.projects and bool(_shaping(s)),
         lambda s: (Field(_shaping(s)[0]), " shapes a high-to-low projection: give --from HIGH (or --from-rule) too")),
    Rule(lambda s: s.cage_distance is not None and (s.cage_front is not None or s.cage_back is not None),
         lambda s: ("give --cage-distance D or --cage-front D1 / --cage-back D2, not both",)),
    Rule(lambda s: s.cage is not None and (s.cage_distance is not None or s.cage_front is not None),
         lambda s: ("--cage CAGE_MESH sets where rays start: drop --cage-distance / --cage-front "
                    "(--cage-back still sets how far they reach below the target)",)),
    Rule(lambda s: s.cage is None and s.cage_distance is None and (s.cage_front is None) != (s.cage_back is None),
         lambda s: ("--cage-front and --cage-back go together (or give --cage-distance D for both)",)),
    Rule(lambda s: s.cage is None and (s.cage_distance == 0 or (s.cage_front == 0 and s.cage_back == 0)),
         lambda s: ("the cage has no depth: rays of length 0 find no source; give a cage distance > 0",)),
    Rule(lambda s: s.projects and s.per_vertex,
         lambda s: ("--from bakes a source into the target's texture atlas: not with --per-vertex",)),
    Rule(lambda s: s.self_occlusion != "all" and s.projects,
         lambda s: (Field("self_occlusion"), " same-mesh groups the meshes whose texels are traced; a high-to-low "
                    "bake traces one source: drop --self-occlusion or --from")),
    Rule(lambda s: s.falloff != "none" and math.isinf(s.max_distance),
         lambda s: (Field("falloff"), f" {s.falloff!r} weighs occluders by their distance over ",
                    Field("max_distance"), ": give ", Field("max_distance"), " too")),
    Rule(lambda s: _gl(s) and s.ignore_backfaces,
         _unsupported_by_gl(lambda s: (Field("ignore_backfaces"),),
                            "its depth map keeps the nearest surface, not the side it faces")),
    Rule(lambda s: _gl(s) and s.self_occlusion != "all",
         _unsupported_by_gl(lambda s: (Field("self_occlusion"), " same-mesh"),
                            "its depth map holds every mesh at once")),
    Rule(lambda s: _gl(s) and s.falloff != "none",
         _unsupported_by_gl(lambda s: (Field("falloff"), f" {s.falloff}"),
                            "its depth test tells occluded from not, not how far the occluder is")),
    Rule(lambda s: _gl(s) and s.spread_angle != 180.0,
         _unsupported_by_gl(lambda s: (Field("spread_angle"), f" {s.spread_angle:g}"),
                            "its lights weigh the whole hemisphere")),
    Rule(lambda s: s.sampler == "lattice" and s.target_error is not None,
         lambda s: (Field("sampler"), " lattice is a fixed set of points per texel, and ", Field("target_error"),
                    "'s rounds add more: give sobol (or auto, which picks it) or drop ", Field("target_error"))),
    Rule(lambda s: MAX_DISTANCE < s.max_distance < math.inf,
         lambda s: (Field("max_distance"), f" {s.max_distance:g} is past what float32 ray tracing can measure "
                    f"(at most {MAX_DISTANCE:g} scene units): give inf for no limit")),
    Rule(lambda s: s.normal_convention != "opengl" and not _engine(s),
         lambda s: (Field("normal_convention"), f" {s.normal_convention} flips the green channel of tangent-space "
                    "maps; object-space B has none: give --bent-space tangent/both (or a --preset) or drop it")),
    Rule(lambda s: bool(s.same_mesh_suffixes) and s.self_occlusion != "same-mesh",
         lambda s: (Field("same_mesh_suffixes"), " groups meshes for ", Field("self_occlusion"),
                    " same-mesh: give that too, or drop it")),
    Rule(lambda s: any(entry_problem(e) for e in s.texel_density),
         lambda s: (Field("texel_density"), " ", next(p for e in s.texel_density if (p := entry_problem(e))))),
    Rule(lambda s: s.resolution * s.supersample > MAX_RESOLUTION,
         lambda s: (Field("resolution"), " x ", Field("supersample"), f" = {s.resolution * s.supersample} exceeds "
                    f"{MAX_RESOLUTION}; lower one of them")),
)


SETTING_KEYS = tuple(spec.key or name for name, spec in specs().items() if spec.in_config)


FIELD_OF_KEY = {spec.key: name for name, spec in specs().items() if spec.key}  # TOML key -> field


SPEED_ONLY = tuple(name for name, spec in specs().items() if spec.speed_only)  # never change a bake's bytes
