"""Views of a bake: one camera (a pinhole on a sphere about the scene), rendered offscreen with
moderngl through gl/context.py (EGL: a GPU, or Mesa llvmpipe on the CPU), or ray cast with Embree
where no GL context can be made, pixel for pixel the same arithmetic (render_views_cpu)."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from ..atlas import Atlas
from ..env.chain import EnvChain, lookup
from ..errors import BackendUnavailable
from ..exchange.images import write_png8
from ..gl.context import check, get_context, renderer, rest
from ..maps import Maps
from ..mesh import Mesh
from ..trace import OcclusionScene

log = logging.getLogger("aobake")


VIEWS = ((30.0, 20.0), (150.0, 25.0), (-90.0, 40.0))  # (azimuth, elevation) degrees; azimuth 0 looks from +z


FOV_DEG = 35.0


PANEL = 320


SUPERSAMPLE = 2  # render 2 x 2 pixels per sheet pixel: silhouettes are antialiased by averaging


VERTEX_SHADER = """
#version 330
uniform mat4 mvp;
in vec3 in_position;
in vec2 in_uv;
out vec2 uv;
void main() {
    gl_Position = mvp * vec4(in_position, 1.0);
    uv = in_uv;
}
"""


# The README's lookup: NAME_latlong.exr (nearest: u wraps at the -z meridian) gives the lat-long
# coordinates of B and the cone's level relative to the hemisphere; one textureLod does the rest.
FRAGMENT_SHADER = """
#version 330
uniform sampler2D ao_map;       // NAME_ao.exr: rgb = B, a = F (rows uploaded top row first)
uniform sampler2D latlong_map;  // NAME_latlong.exr: r, g = lat-long (u, v) of B, b = relative level
uniform sampler2D env;          // prefiltered lat-long chain (env.chain.prefilter), repeat in s, clamp in t
uniform float hemisphere_level; // log2(env width / 64)
uniform int lit;
in vec2 uv;
out vec4 color;
void main() {
    vec2 st = vec2(uv.x, 1.0 - uv.y);  // OBJ v = 0 is the image's bottom row
    float F = texture(ao_map, st).a;
    if (lit == 0) {
        color = vec4(vec3(F), 1.0);
        return;
    }
    vec3 ll = texture(latlong_map, st).rgb;
    color = vec4(F * textureLod(env, ll.xy, max(hemisphere_level + ll.z, 0.0)).rgb, 1.0);
}
"""


@dataclass(frozen=True)
class PreviewInputs:
    """What a sheet shows: the mesh with its atlas, the maps, NAME_latlong.exr's pixels."""

    name: str
    mesh: Mesh
    atlas: Atlas
    maps: Maps
    latlong: np.ndarray  # (R, R, >= 3) float32: u, v, relative level


@dataclass(frozen=True)
class Camera:
    eye: np.ndarray  # (3,)
    forward: np.ndarray
    right: np.ndarray
    up: np.ndarray
    near: float
    far: float


def camera(center: np.ndarray, radius: float, azimuth: float, elevation: float) -> Camera:
    """Pinhole camera on a sphere about the scene looking at its centre, +y up, FOV_DEG wide."""
    az, el = math.radians(azimuth), math.radians(elevation)
    forward = -np.array([math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    distance = radius * 1.08 / math.sin(math.radians(FOV_DEG) / 2)
    eye = np.asarray(center, dtype=np.float64) - forward * distance
    return Camera(eye, forward, right, up, max(distance - 1.5 * radius, 1e-3 * distance), distance + 1.5 * radius)


def view_projection(cam: Camera) -> np.ndarray:
    """(4, 4) float64 projection @ view, OpenGL clip space (column vectors)."""
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = cam.right, cam.up, -cam.forward
    view[:3, 3] = -view[:3, :3] @ cam.eye
    f = 1.0 / math.tan(math.radians(FOV_DEG) / 2)
    n, far = cam.near, cam.far
    proj = np.array([[f, 0, 0, 0], [0, f, 0, 0], [0, 0, (far + n) / (n - far), 2 * far * n / (n - far)],
                     [0, 0, -1, 0]])
    return proj @ view


def pixel_directions(cam: Camera, size: int) -> np.ndarray:
    """(size, size, 3) unit ray directions through pixel centres, row 0 at the top."""
    s = (np.arange(size) + 0.5) / size * 2 - 1
    px, py = np.meshgrid(s, -s)
    t = math.tan(math.radians(FOV_DEG) / 2)
    d = cam.forward + (px[..., None] * t) * cam.right + (py[..., None] * t) * cam.up
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


@dataclass(frozen=True)
class Render:
    """One view: F (size, size), lit radiance (size, size, 3) or None, coverage (size, size) float."""

    F: np.ndarray
    lit: np.ndarray | None
    coverage: np.ndarray


def render_views(inputs: PreviewInputs, chain: EnvChain | None, size: int = PANEL, views=VIEWS,
                 supersample: int = SUPERSAMPLE, ctx=None) -> list[Render]:
    """Render every view offscreen with moderngl (ctx from gl/context.py unless given)."""
    ctx = ctx or get_context()
    full = size * supersample
    prog = ctx.program(vertex_shader=VERTEX_SHADER, fragment_shader=FRAGMENT_SHADER)
    positions = inputs.mesh.vertices[inputs.atlas.vmapping]
    vertices = np.concatenate([positions, inputs.atlas.uv], axis=1).astype("f4")
    vbo = ctx.buffer(vertices.tobytes())
    ibo = ctx.buffer(inputs.atlas.faces.astype("i4").tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "3f 2f", "in_position", "in_uv")], index_buffer=ibo)
    textures = _upload_textures(ctx, inputs, chain)
    color = ctx.texture((full, full), 4, dtype="f4")
    depth = ctx.depth_texture((full, full))
    fbo = ctx.framebuffer(color_attachments=[color], depth_attachment=depth)
    for unit, name in enumerate(("ao_map", "latlong_map", "env")):
        if name in prog and name in textures:
            prog[name].value = unit
            textures[name].use(unit)
    if "hemisphere_level" in prog and chain is not None:
        prog["hemisphere_level"].value = float(len(chain.levels) - 1)
    out = []
    try:
        for az, el in views:
            cam = camera(inputs.mesh.center, inputs.mesh.radius, az, el)
            prog["mvp"].write(view_projection(cam).T.astype("f4").tobytes())  # GL reads column-major
            shots = []
            for lit in ((0, 1) if chain is not None else (0,)):
                prog["lit"].value = lit
                fbo.use()
                ctx.enable_only(ctx.DEPTH_TEST)  # the shared context may hold another pass's blending
                ctx.depth_func = "<"
                fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
                vao.render()
                check(ctx, "rendering a preview view")
                pixels = np.frombuffer(fbo.read(components=4, dtype="f4"), dtype="f4").reshape(full, full, 4)
                shots.append(pixels[::-1])  # GL's first row is the bottom
            F = _downsample(shots[0][..., 0], supersample)
            coverage = _downsample(shots[0][..., 3], supersample)
            lit_img = _downsample(shots[1][..., :3], supersample) if chain is not None else None
            out.append(Render(F, lit_img, coverage))
    finally:
        rest(ctx)
        for obj in (fbo, color, depth, vao, vbo, ibo, prog, *textures.values()):
            obj.release()
    return out


def _upload_textures(ctx, inputs: PreviewInputs, chain: EnvChain | None) -> dict:
    """ao_map (linear), latlong_map (nearest) and the env chain with its own mip levels."""
    res = inputs.maps.resolution
    ao = np.concatenate([inputs.maps.B, inputs.maps.F[..., None]], axis=-1).astype("f4")
    textures = {"ao_map": ctx.texture((res, res), 4, ao.tobytes(), dtype="f4")}
    ll = np.ascontiguousarray(inputs.latlong[..., :3], dtype="f4")
    textures["latlong_map"] = ctx.texture((res, res), 3, ll.tobytes(), dtype="f4")
    textures["latlong_map"].filter = (ctx.NEAREST, ctx.NEAREST)
    for t in textures.values():
        t.repeat_x = t.repeat_y = False
    if chain is not None:
        h, w = chain.levels[0].shape[:2]
        env = ctx.texture((w, h), 3, np.ascontiguousarray(chain.levels[0]).tobytes(), dtype="f4")
        env.build_mipmaps(0, len(chain.levels) - 1)  # allocates the levels (and sets GL_TEXTURE_MAX_LEVEL)
        for level, img in enumerate(chain.levels[1:], start=1):
            env.write(np.ascontiguousarray(img).tobytes(), level=level)
        env.filter = (ctx.LINEAR_MIPMAP_LINEAR, ctx.LINEAR)
        env.repeat_x, env.repeat_y = True, False
        textures["env"] = env
    return textures


def _downsample(img: np.ndarray, k: int) -> np.ndarray:
    if k == 1:
        return img.copy()
    h, w = img.shape[:2]
    return img.reshape(h // k, k, w // k, k, *img.shape[2:]).mean(axis=(1, 3))


def render_views_cpu(inputs: PreviewInputs, chain: EnvChain | None, size: int = PANEL, views=VIEWS,
                     supersample: int = SUPERSAMPLE) -> list[Render]:
    """The same views ray cast with Embree: the fragment shader's arithmetic in numpy."""
    scene = OcclusionScene(inputs.mesh)
    full = size * supersample
    res = inputs.maps.resolution
    out = []
    for az, el in views:
        cam = camera(inputs.mesh.center, inputs.mesh.radius, az, el)
        d = pixel_directions(cam, full).reshape(-1, 3)
        o = np.broadcast_to(cam.eye - scene.center, d.shape)
        hits = scene.first_hits(o, d)
        ok = hits.face >= 0
        uv = np.einsum("nk,nkd->nd", hits.bary[ok], inputs.atlas.uv[inputs.atlas.faces[hits.face[ok]]])
        F = np.zeros(len(d))
        F[ok] = sample_map(inputs.maps.F, uv)
        lit = None
        if chain is not None:
            col = np.clip((uv[:, 0] * res).astype(np.int64), 0, res - 1)  # GL_NEAREST
            row = np.clip(((1 - uv[:, 1]) * res).astype(np.int64), 0, res - 1)
            ll = inputs.latlong[row, col, :3].astype(np.float64)
            level = np.maximum(len(chain.levels) - 1 + ll[:, 2], 0.0)
            lit = np.zeros((len(d), 3))
            lit[ok] = F[ok, None] * lookup(chain, ll[:, :2], level)
            lit = _downsample(lit.reshape(full, full, 3), supersample)
        out.append(Render(_downsample(F.reshape(full, full), supersample),
                          lit, _downsample(ok.reshape(full, full).astype(np.float64), supersample)))
    return out


def render(inputs: PreviewInputs, chain: EnvChain | None, size: int = PANEL, views=VIEWS) -> tuple[list, str]:
    """(renders, 'gl: RENDERER' or 'embree') by GL when a context can be made, else by Embree."""
    try:
        ctx = get_context()
        return render_views(inputs, chain, size, views, ctx=ctx), f"gl: {renderer(ctx)}"
    except BackendUnavailable as exc:
        log.warning("preview: %s; ray casting with Embree instead", exc)
        return render_views_cpu(inputs, chain, size, views), "embree"


DEMO_VIEWS = ((0.0, 20.0), (60.0, 25.0), (-120.0, 35.0))  # (azimuth, elevation) in degrees, +y up


def sample_map(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Sample (R, R[, c]) `image` at (n, 2) OBJ-convention uv (v = 0 bottom row), clamped."""
    res = image.shape[0]
    x = np.clip(uv[:, 0] * res - 0.5, 0, res - 1)
    y = np.clip((1.0 - uv[:, 1]) * res - 0.5, 0, res - 1)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.minimum(x0 + 1, res - 1), np.minimum(y0 + 1, res - 1)
    fx, fy = x - x0, y - y0
    if image.ndim == 3:
        fx, fy = fx[:, None], fy[:, None]
    top = image[y0, x0] * (1 - fx) + image[y0, x1] * fx
    bottom = image[y1, x0] * (1 - fx) + image[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def camera_rays(center, radius, azimuth, elevation, size: int):
    """Pinhole camera on a sphere around the scene, looking at its centre, +y up.

    Returns origins (size*size, 3) and unit directions (size*size, 3), float64, row-major from the top.
    """
    az, el = np.radians(azimuth), np.radians(elevation)
    forward = -np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    fov = np.radians(35.0)
    eye = center - forward * (radius * 1.1 / np.sin(fov / 2))
    s = (np.arange(size) + 0.5) / size * 2 - 1
    px, py = np.meshgrid(s, -s)
    t = np.tan(fov / 2)
    d = forward + (px.ravel()[:, None] * t) * right + (py.ravel()[:, None] * t) * up
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.broadcast_to(eye, d.shape).copy(), d


def render_F(mesh: Mesh, atlas: Atlas, maps: Maps, size: int = 384, views=DEMO_VIEWS) -> np.ndarray:
    """(size, size * len(views), 3) float image: the model shaded by F alone, gray background."""
    scene = OcclusionScene(mesh)
    panels = []
    for az, el in views:
        o, d = camera_rays(scene.center, scene.radius, az, el, size)
        hits = scene.first_hits(o - scene.center, d)
        img = np.full((size * size, 3), 0.18)
        ok = hits.face >= 0
        uv = np.einsum("nk,nkd->nd", hits.bary[ok], atlas.uv[atlas.faces[hits.face[ok]]])
        img[ok] = sample_map(maps.F, uv)[:, None]
        panels.append(img.reshape(size, size, 3))
    return np.concatenate(panels, axis=1)


def write_preview(path: str, mesh: Mesh, atlas: Atlas, maps: Maps, size: int = 384) -> str:
    write_png8(path, render_F(mesh, atlas, maps, size) ** (1 / 2.2))
    return path
