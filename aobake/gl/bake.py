"""Many-lights shadow-map bake: F and B of the core bake's texel points, accumulated on the GPU.

For each of L directional lights: (1) a depth map of the mesh, orthographic along the light and
fitted to the bounding sphere; (2) a pass over every surface point that tests it against the
depth map and adds (w vis l, w vis) to a float32 RGBA target by additive blending (lights go
in batches of MAX_BATCH depth maps per pass, see ShadowAccumulator). The target is read once at
the end. F = sum w vis / sum w, B = normalize(sum w vis l), with the total weight sum w computed
exactly on the CPU (it does not depend on visibility).

Coverage: the points are the core bake's Texels (its conservative UV raster), stored once in
float32 textures and drawn as one full-target triangle per pass, so every texel the ray tracer
bakes gets a GL value at the very same surface point. Rasterizing the mesh in UV space on the
GPU would drop triangles thinner than a texel and the border texels a conservative raster
keeps. Drawing each point as GL_POINTS at its UV pixel would match coverage too, but measured on
llvmpipe (bunny, 1024^2) its pass is 2-3x slower than a full-target pass, and a compact point
target needs memory for covered points only, not for the whole fine grid.

What a shadow map cannot do: it stores only the first surface towards each light, so an
occluder farther than --max-distance cannot be told from a nearer one behind it; max_distance
is refused (ConfigError) rather than approximated, and so are the scene controls that need a
hit's side, distance or mesh (ignore_backfaces, falloff, same-mesh) and the spread angle
(aobake.config). Occluder meshes are drawn into the depth maps with the baked mesh (the light
view is fitted to the sphere about the baked mesh's centre that holds them all), and the ground
half-space is exact: it blocks every light below the horizon (l_y < 0) of the points above it
and every light of the points below it, so those lights are left out of the accumulation.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from importlib import resources

import numpy as np

from ..config import BakeSettings
from ..maps import Maps, PointSums, reduce_to_maps
from ..mesh import Mesh
from ..occlusion.clearance import ClearanceScene, cleared_origins
from ..progress import NULL_PROGRESS, Stopwatch
from ..surface import Texels
from .context import check, get_context, rest
from .lights import light_directions, light_frames, weight_sums

POINT_TARGET_WIDTH = 4096  # compact point target rows; height grows with the point count


TILE_POINTS = 4096 * 4096  # points per target: 16M points hold 1 GiB of float32 textures


MAX_BATCH = 8  # lights per accumulation pass (shaders/accumulate_frag.glsl has the same)


SYNC_EVERY = 32  # lights between ctx.finish(): bounds queued work and keeps the ETA honest


DEPTH_ULPS = 8 * 2.0**-24  # 24-bit depth quantization plus float32 rounding of dot products


SUBPIXEL = 2.0**-8  # GL_SUBPIXEL_BITS = 8: snapping moves a vertex by at most sqrt(2) / 512 texel


SPHERE_MARGIN = 1.001  # the fitted view keeps the bounding sphere's rim off the clip planes


BAND_RAYS_PER_CHUNK = 1 << 20  # shadow_band: rays per Embree call


BAND_OFFSETS = 8  # shadow_band: displaced rays per light, evenly round the farthest tap's circle


@dataclass(frozen=True)
class PointFrame:
    """The surface points of a bake as the GPU sees them (recentred float32).

    position : (n, 3) float32  surface point minus the scene centre (smooth-surface lift applied)
    normal : (n, 3) float32    unit shading normal
    geo : (n, 3) float32       unit geometric normal on the shading normal's side
    """

    position: np.ndarray
    normal: np.ndarray
    geo: np.ndarray
    contact: np.ndarray | None = None  # (n,) bool: no lift clears nearby geometry (F = 0, as in the RT bake)


def point_frame(mesh: Mesh, texels: Texels) -> PointFrame:
    """The bake points, lifted exactly as the ray tracer lifts its ray origins.

    The same smooth-surface (shadow-terminator) lift as the RT path keeps the two bakes
    comparable on coarse meshes: both look from the surface the vertex normals describe, and
    both check each lift against nearby geometry (aobake.occlusion.clearance).
    """
    side = np.sign(np.einsum("nd,nd->n", texels.normal, texels.geo_normal))
    side[side == 0] = 1.0
    clearance = ClearanceScene(mesh, mesh.center, max(mesh.radius, 1e-300))
    origins, contact = cleared_origins(mesh, texels, clearance)
    return PointFrame(origins, texels.normal.astype(np.float32),
                      (side[:, None] * texels.geo_normal).astype(np.float32), contact)


def bias_settings(shadow_resolution: int, radius: float, pcf: int) -> dict:
    """Depth-test biases, derived for a plane (see accumulate_frag.glsl).

    A tap is at most (pcf + 1/2) * sqrt(2) texels from the point's projection; a plane tilted
    by theta from the light rises by |s| tan(theta) over a lateral step s, and a normal offset d
    puts the point d / cos(theta) in front of its plane, so d = |s| sin(theta) clears every tap.
    The slope term covers vertex snapping to 1/256 texel in the depth pass; the constant covers
    24-bit depth quantization and float32 rounding.
    """
    texel_world = 2.0 * SPHERE_MARGIN * radius / shadow_resolution
    return {
        "offset_texels": math.sqrt(2.0) * (pcf + 0.5),
        "texel_world": texel_world,
        "depth_bias": DEPTH_ULPS,
        "slope_bias": SUBPIXEL * texel_world * 0.5 / (SPHERE_MARGIN * radius),  # world -> window depth
    }


class ShadowAccumulator:
    """GL objects of one bake: a batch of depth maps, the point textures and the targets.

    Lights go through in batches: `batch` depth passes, then one accumulation pass that sums
    the batch in float32 registers and blends the sum into the target. A pass that samples a
    depth map must wait for it to be drawn, so one wait per batch instead of one per light lets
    the driver draw depth maps while it shades points (1.3-1.5x on llvmpipe). float16 targets
    take one light per blend, as the lecture's 16-bit accumulation would.
    """

    def __init__(self, ctx, mesh: Mesh, frame: PointFrame, settings: BakeSettings, extra=None):
        """extra : (vertices (V, 3), faces (T, 3)) of occluder triangles drawn with the mesh, or None."""
        self.ctx = ctx
        self.n = len(frame.position)
        self.radius = max(mesh.radius, 1e-300) if extra is None else view_radius(mesh, extra[0])
        self.inv_radius = 1.0 / (SPHERE_MARGIN * self.radius)
        self.settings = settings
        self.batch = MAX_BATCH if settings.accum == "float32" else 1
        size = settings.shadow_resolution
        self.depth_prog = ctx.program(vertex_shader=_shader("depth_vert.glsl"),
                                      fragment_shader=_shader("depth_frag.glsl"))
        self.accum_prog = ctx.program(vertex_shader=_shader("accumulate_vert.glsl"),
                                      fragment_shader=_shader("accumulate_frag.glsl"))
        # GL works in float32: recentre so coordinates keep their low bits
        vertices = (mesh.vertices - mesh.center).astype(np.float32)
        faces = mesh.faces
        if extra is not None:
            faces = np.concatenate([faces, np.asarray(extra[1], np.int64) + len(vertices)])
            vertices = np.concatenate([vertices, (np.asarray(extra[0], np.float64) - mesh.center).astype(np.float32)])
        self.vbo = ctx.buffer(vertices.tobytes())
        self.ibo = ctx.buffer(faces.astype(np.uint32).tobytes())
        self.depth_vao = ctx.vertex_array(self.depth_prog, [(self.vbo, "3f", "in_position")], self.ibo)
        self.shadows = [self._depth_map(size) for _ in range(self.batch)]
        self.accum_vao = ctx.vertex_array(self.accum_prog, [])
        self.tiles = [self._tile(frame, s, min(s + TILE_POINTS, self.n)) for s in range(0, self.n, TILE_POINTS)]
        uniforms = dict(bias_settings(size, self.radius, settings.pcf), inv_radius=self.inv_radius,
                        pcf=settings.pcf, uniform_weighting=settings.weighting == "uniform",
                        position_tex=0, normal_tex=1, geo_tex=2)
        for name, value in uniforms.items():
            self.accum_prog[name].value = value
        self.accum_prog["shadow_maps"].value = [3 + k for k in range(MAX_BATCH)]
        self.depth_prog["inv_radius"].value = self.inv_radius
        check(ctx, "setting up the GL bake")

    def _depth_map(self, size: int):
        ctx = self.ctx
        tex = ctx.depth_texture((size, size))
        tex.compare_func = ""  # raw depth values: the shader compares (and filters, PCF)
        tex.filter = (ctx.NEAREST, ctx.NEAREST)
        tex.repeat_x = tex.repeat_y = False
        return tex, ctx.framebuffer(depth_attachment=tex)

    def _tile(self, frame: PointFrame, start: int, stop: int) -> dict:
        """Point textures and a cleared accumulation target for points start..stop."""
        ctx, count = self.ctx, stop - start
        width = min(POINT_TARGET_WIDTH, count)
        height = -(-count // width)

        def texture(values):
            data = np.zeros((width * height, 4), dtype=np.float32)  # padding: zero normal, weight 0
            data[:count, :3] = values[start:stop]
            tex = ctx.texture((width, height), 4, data.tobytes(), dtype="f4")
            tex.filter = (ctx.NEAREST, ctx.NEAREST)
            return tex

        target = ctx.texture((width, height), 4, dtype=self.dtype)
        fbo = ctx.framebuffer(color_attachments=[target])
        fbo.clear(0.0, 0.0, 0.0, 0.0)
        return {"start": start, "stop": stop, "target": target, "fbo": fbo,
                "inputs": [texture(frame.position), texture(frame.normal), texture(frame.geo)]}

    @property
    def dtype(self) -> str:
        return "f4" if self.settings.accum == "float32" else "f2"

    def add_lights(self, l: np.ndarray, t: np.ndarray, b: np.ndarray) -> None:
        """Depth passes, then one accumulation pass per tile, for up to `batch` lights.

        l, t, b : (k, 3) float64 light directions and shadow-map axes, k <= batch.
        """
        ctx, k = self.ctx, len(l)
        ctx.disable(ctx.BLEND)
        ctx.enable(ctx.DEPTH_TEST)
        ctx.depth_func = "<"
        for i in range(k):
            for name, v in (("light_l", l[i]), ("light_t", t[i]), ("light_b", b[i])):
                self.depth_prog[name].value = tuple(map(float, v))
            _, fbo = self.shadows[i]
            fbo.use()
            fbo.clear(depth=1.0)
            self.depth_vao.render(ctx.TRIANGLES)  # no culling: both sides occlude, as for rays
        check(ctx, "the depth passes")
        ctx.disable(ctx.DEPTH_TEST)
        ctx.enable(ctx.BLEND)
        ctx.blend_func = ctx.ONE, ctx.ONE
        ctx.blend_equation = ctx.FUNC_ADD
        pad = [(0.0, 0.0, 1.0)] * (MAX_BATCH - k)  # unused slots: the shader stops at `batch`
        for name, v in (("light_l", l), ("light_t", t), ("light_b", b)):
            self.accum_prog[name].value = [tuple(map(float, row)) for row in v] + pad
        self.accum_prog["batch"].value = k
        for i in range(MAX_BATCH):  # every sampler slot bound, unused ones to a real depth map
            self.shadows[min(i, k - 1)][0].use(location=3 + i)
        for tile in self.tiles:
            tile["fbo"].use()
            for unit, tex in enumerate(tile["inputs"]):
                tex.use(location=unit)
            self.accum_vao.render(ctx.TRIANGLES, vertices=3)
        check(ctx, "the accumulation pass")

    def read(self) -> np.ndarray:
        """(n, 4) float64 accumulated (sum w vis l, sum w vis) per point, read once."""
        out = np.zeros((self.n, 4))
        for tile in self.tiles:
            data = np.frombuffer(tile["target"].read(), dtype=self.dtype).reshape(-1, 4)
            out[tile["start"]:tile["stop"]] = data[:tile["stop"] - tile["start"]]
        check(self.ctx, "reading the accumulation target")
        return out

    def release(self) -> None:
        rest(self.ctx)
        objects = [self.depth_vao, self.accum_vao, self.vbo, self.ibo, self.depth_prog, self.accum_prog]
        for tex, fbo in self.shadows:
            objects += [fbo, tex]
        for tile in self.tiles:
            objects += [tile["fbo"], tile["target"], *tile["inputs"]]
        for obj in objects:
            obj.release()


def view_radius(mesh: Mesh, extra_vertices: np.ndarray) -> float:
    """Radius about the baked mesh's centre of the sphere that holds it and the occluders."""
    far = np.linalg.norm(np.asarray(extra_vertices, np.float64) - mesh.center, axis=1).max(initial=0.0)
    return max(mesh.radius, float(far), 1e-300)


def accumulate(mesh: Mesh, frame: PointFrame, directions: np.ndarray, settings: BakeSettings,
               progress=NULL_PROGRESS, ctx=None, extra=None) -> tuple[np.ndarray, dict]:
    """Run every light through the GPU; returns ((n, 4) float64 sums, timing info).

    directions : (L, 3) float64 unit vectors towards the lights.
    extra : (vertices, faces) of occluder triangles drawn into the depth maps too, or None.
    """
    ctx = ctx or get_context()
    t_setup = time.perf_counter()
    acc = ShadowAccumulator(ctx, mesh, frame, settings, extra)
    t, b = light_frames(directions)
    L = len(directions)
    progress.start("gl", L * acc.n, unit="point-lights")
    try:
        t0, c0 = time.perf_counter(), time.process_time()  # CPU time counts llvmpipe's threads too
        since_sync = 0
        for s in range(0, L, acc.batch):
            e = min(s + acc.batch, L)
            acc.add_lights(directions[s:e], t[s:e], b[s:e])
            since_sync += e - s
            if since_sync >= SYNC_EVERY or e == L:
                ctx.finish()
                progress.advance(since_sync * acc.n)
                since_sync = 0
        lights_seconds = time.perf_counter() - t0
        lights_cpu = time.process_time() - c0
        sums = acc.read()
        read_seconds = time.perf_counter() - t0 - lights_seconds
    finally:
        acc.release()
        progress.finish()
    info = {"renderer": ctx.info.get("GL_RENDERER"), "gl_version": ctx.info.get("GL_VERSION"),
            "setup_seconds": round(t0 - t_setup, 4), "light_seconds": round(lights_seconds, 4),
            "read_seconds": round(read_seconds, 4), "seconds_per_light": round(lights_seconds / max(1, L), 6),
            "cpu_seconds_per_light": round(lights_cpu / max(1, L), 6), "batch": acc.batch, "tiles": len(acc.tiles)}
    return sums, info


def point_sums(accum: np.ndarray, total: np.ndarray, total_sq: np.ndarray, normal: np.ndarray) -> PointSums:
    """PointSums from GPU sums and exact weight totals.

    The sums are rescaled to Kish's effective sample count n_eff = (sum w)^2 / sum w^2, so that
    reduce_to_maps's binomial standard error sqrt(F (1 - F) / (n_eff - 1)) is that of L
    independent lights with these weights: an upper estimate for a Fibonacci set, whose
    quadrature error falls faster than 1/sqrt(L) (seed to seed, about a third of it on the
    shared spot at 128 lights). F = clear / total is unchanged.
    """
    n_eff = np.divide(total * total, total_sq, out=np.zeros_like(total), where=total_sq > 0)
    scale = np.divide(n_eff, total, out=np.zeros_like(total), where=total > 0)
    # rounding in the target must not make F > 1 (clear <= total termwise keeps every pooled sum so)
    clear = np.minimum(accum[:, 3] * scale, n_eff)
    return PointSums(clear, n_eff, accum[:, :3] * scale[:, None], normal)


def compute_gl_maps(mesh: Mesh, texels: Texels, settings: BakeSettings, progress=NULL_PROGRESS,
                    occluders=None, watch: Stopwatch | None = None) -> tuple[Maps, dict]:
    """Shadow-map bake of the texels; returns (Maps, info for the manifest).

    The texels carry their surface points (the rasterization is shared with the ray tracer).
    Raises BackendUnavailable when no GL context can be made, GLError when a pass sets a GL error.
    (BakeSettings refuses a finite max_distance for the GL methods before any work.)
    occluders : aobake.occlusion.occluders.SceneOccluders (occluder meshes, the ground), or None.
    A pipeline.Backend, as pipeline.compute_rt_maps is; timed as 'gl' on `watch`.
    """
    with (watch or Stopwatch())("gl"):
        return _gl_maps(mesh, texels, settings, progress, occluders)


def _gl_maps(mesh: Mesh, texels: Texels, settings: BakeSettings, progress, occluders) -> tuple[Maps, dict]:
    t0 = time.perf_counter()
    directions = light_directions(settings.lights, settings.seed)
    frame = point_frame(mesh, texels)
    total, total_sq = weight_sums(frame.normal, directions, settings.weighting)
    t_prepare = time.perf_counter() - t0
    extra = None
    if occluders is not None and len(occluders.faces):
        extra = (occluders.vertices, occluders.faces)
    drawn, under = directions, None
    if occluders is not None and occluders.ground is not None:
        drawn, under = ground_lights(frame, directions, occluders.ground - float(mesh.center[1]))
    accum, info = accumulate(mesh, frame, drawn, settings, progress, extra=extra)
    if under is not None:
        accum[under] = 0.0  # inside the solid ground: every light is blocked
    sums = point_sums(accum, total, total_sq, texels.normal)
    sums.clear[frame.contact] = 0.0  # in contact: no light reaches them, as the ray tracer does not trace them
    sums.direction[frame.contact] = 0.0
    maps = reduce_to_maps(texels.texel, sums, settings.resolution)
    if occluders is not None:
        info = dict(info, scene={"occluder_triangles": int(len(occluders.faces)), "occluder_triangles_culled": 0,
                                 "ground_height": occluders.ground, "lights_drawn": int(len(drawn))})
    info = {"method": "gl", "lights": settings.lights, "shadow_resolution": settings.shadow_resolution,
            "accum": settings.accum, "pcf": settings.pcf, "weighting": settings.weighting,
            "points": len(texels), "prepare_seconds": round(t_prepare, 4), **info,
            "seconds": round(time.perf_counter() - t0, 4)}
    progress.note(f"gl: {settings.lights} lights in {info['light_seconds']:.1f} s "
                  f"({1e3 * info['seconds_per_light']:.1f} ms per light, {info['renderer']})")
    return maps, info


def ground_lights(frame: PointFrame, directions: np.ndarray, ground: float):
    """(lights to draw, (n,) bool points under the ground) for the ground half-space y <= ground
    (recentred): from a point above it a light at l_y < 0 is always behind the ground, from a
    point below it every light is, so those are exact without a depth map."""
    return directions[directions[:, 1] >= 0.0], frame.position[:, 1].astype(np.float64) < ground


def _shader(name: str) -> str:
    return (resources.files("aobake.gl") / "shaders" / name).read_text(encoding="utf-8")
