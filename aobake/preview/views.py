"""Views of a bake: one camera (a pinhole on a sphere about the scene), rendered offscreen with
moderngl through gl/context.py (EGL: a GPU, or Mesa llvmpipe on the CPU), or ray cast with Embree
where no GL context can be made, pixel for pixel the same arithmetic (render_views_cpu)."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from ..atlas import Atlas
from ..embreescene import shared_scene
from ..env.chain import EnvChain, lookup
from ..errors import BackendUnavailable
from ..gl.context import check, get_context, renderer, rest
from ..maps import Maps
from ..mesh import Mesh

log = logging.getLogger("aobake")


VIEWS = ((30.0, 20.0), (150.0, 25.0), (-90.0, 40.0))  # (azimuth, elevation) degrees; azimuth 0 looks from +z


FOV_DEG = 35.0


PANEL = 320


SUPERSAMPLE = 2  # render 2 x 2 pixels per sheet pixel: silhouettes are antialiased by averaging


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


KEY_AMBIENT = 0.3  # F x (KEY_AMBIENT + (1 - KEY_AMBIENT) max(0, n . l)): shape from a key light, dimmed by F


def key_light(cam: Camera) -> np.ndarray:
    """(3,) unit direction towards the key light: over the camera's left shoulder."""
    d = -0.7 * cam.forward + 0.55 * cam.up - 0.45 * cam.right
    return d / np.linalg.norm(d)


VERTEX_SHADER = """
#version 330
uniform mat4 mvp;
in vec3 in_position;
in vec2 in_uv;
in vec3 in_normal;
in float in_f;
out vec2 uv;
out vec3 normal;
out vec3 position;
out float vertex_F;
void main() {
    gl_Position = mvp * vec4(in_position, 1.0);
    uv = in_uv;
    normal = in_normal;
    position = in_position;
    vertex_F = in_f;
}
"""


# The README's lookup: NAME_latlong.exr (nearest: u wraps at the -z meridian) gives the lat-long
# coordinates of B and the cone's level relative to the hemisphere; one textureLod does the rest.
# Unlit views: r = F x key light (KEY_AMBIENT + (1 - KEY_AMBIENT) max(0, n.l), n turned to the
# eye), g = F itself.
FRAGMENT_SHADER = """
#version 330
uniform sampler2D ao_map;       // NAME_ao.exr: rgb = B, a = F (rows uploaded top row first)
uniform sampler2D latlong_map;  // NAME_latlong.exr: r, g = lat-long (u, v) of B, b = relative level
uniform sampler2D env;          // prefiltered lat-long chain (env.chain.prefilter), repeat in s, clamp in t
uniform float hemisphere_level; // log2(env width / 64)
uniform int lit;
uniform int per_vertex;         // F from the vertices (per-vertex bakes), not from ao_map
uniform vec3 eye;
uniform vec3 key;
uniform float ambient;
in vec2 uv;
in vec3 normal;
in vec3 position;
in float vertex_F;
out vec4 color;
void main() {
    vec2 st = vec2(uv.x, 1.0 - uv.y);  // OBJ v = 0 is the image's bottom row
    float F = per_vertex == 1 ? vertex_F : texture(ao_map, st).a;
    if (lit == 0) {
        vec3 n = normalize(normal);
        if (dot(n, eye - position) < 0.0) n = -n;
        color = vec4(F * (ambient + (1.0 - ambient) * max(dot(n, key), 0.0)), F, 0.0, 1.0);
        return;
    }
    vec3 ll = texture(latlong_map, st).rgb;
    color = vec4(F * textureLod(env, ll.xy, max(hemisphere_level + ll.z, 0.0)).rgb, 1.0);
}
"""


@dataclass(frozen=True)
class PreviewInputs:
    """What a row of a sheet shows: the mesh with its atlas and maps, or per-vertex F.

    maps : Maps or None             None for per-vertex bakes (vertex_F instead)
    latlong : (R, R, >= 3) or None  NAME_latlong.exr's u, v, relative level (lit views only)
    vertex_F : (V,) or None         per-vertex bakes: F at each atlas vertex
    """

    name: str
    mesh: Mesh
    atlas: Atlas
    maps: Maps | None
    latlong: np.ndarray | None = None
    vertex_F: np.ndarray | None = None


@dataclass(frozen=True)
class Render:
    """One view: F (size, size) as it is, shaded = F x key light (size, size), lit radiance
    (size, size, 3) or None, coverage (size, size) float."""

    F: np.ndarray
    shaded: np.ndarray
    lit: np.ndarray | None
    coverage: np.ndarray


def render_views(inputs: PreviewInputs, chain: EnvChain | None, size: int = PANEL, views=VIEWS,
                 supersample: int = SUPERSAMPLE, ctx=None) -> list[Render]:
    """Render every view offscreen with moderngl (ctx from gl/context.py unless given)."""
    ctx = ctx or get_context()
    full = size * supersample
    prog = ctx.program(vertex_shader=VERTEX_SHADER, fragment_shader=FRAGMENT_SHADER)
    positions, normals = vertex_attributes(inputs)
    vf = inputs.vertex_F if inputs.vertex_F is not None else np.zeros(len(positions))
    vertices = np.concatenate([positions, inputs.atlas.uv, normals, vf[:, None]], axis=1).astype("f4")
    vbo = ctx.buffer(vertices.tobytes())
    ibo = ctx.buffer(inputs.atlas.faces.astype("i4").tobytes())
    layout = [(vbo, "3f 2f 3f 1f", "in_position", "in_uv", "in_normal", "in_f")]
    vao = ctx.vertex_array(prog, layout, index_buffer=ibo)
    textures = _upload_textures(ctx, inputs, chain)
    color = ctx.texture((full, full), 4, dtype="f4")
    depth = ctx.depth_texture((full, full))
    fbo = ctx.framebuffer(color_attachments=[color], depth_attachment=depth)
    for unit, name in enumerate(("ao_map", "latlong_map", "env")):
        if name in prog and name in textures:
            prog[name].value = unit
            textures[name].use(unit)
    uniforms = {"hemisphere_level": float(len(chain.levels) - 1) if chain is not None else 0.0,
                "per_vertex": int(inputs.maps is None), "ambient": KEY_AMBIENT}
    for name, value in uniforms.items():
        if name in prog:
            prog[name].value = value
    out = []
    try:
        for az, el in views:
            cam = camera(inputs.mesh.center, inputs.mesh.radius, az, el)
            prog["mvp"].write(view_projection(cam).T.astype("f4").tobytes())  # GL reads column-major
            for name, vec in (("eye", cam.eye), ("key", key_light(cam))):
                if name in prog:
                    prog[name].value = tuple(float(x) for x in vec)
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
            shaded = _downsample(shots[0][..., 0], supersample)
            F = _downsample(shots[0][..., 1], supersample)
            coverage = _downsample(shots[0][..., 3], supersample)
            lit_img = _downsample(shots[1][..., :3], supersample) if chain is not None else None
            out.append(Render(F, shaded, lit_img, coverage))
    finally:
        rest(ctx)
        for obj in (fbo, color, depth, vao, vbo, ibo, prog, *textures.values()):
            obj.release()
    return out


def vertex_attributes(inputs: PreviewInputs) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) positions and unit normals of the atlas vertices."""
    return inputs.mesh.vertices[inputs.atlas.vmapping], inputs.mesh.normals[inputs.atlas.vmapping]


def _upload_textures(ctx, inputs: PreviewInputs, chain: EnvChain | None) -> dict:
    """ao_map (linear), latlong_map (nearest) and the env chain with its own mip levels."""
    textures = {}
    if inputs.maps is not None:
        res = inputs.maps.resolution
        ao = np.concatenate([inputs.maps.B, inputs.maps.F[..., None]], axis=-1).astype("f4")
        textures["ao_map"] = ctx.texture((res, res), 4, ao.tobytes(), dtype="f4")
    if inputs.latlong is not None and chain is not None:
        res = inputs.latlong.shape[0]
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
    scene = shared_scene(inputs.mesh)[0]  # the bake's own scene when this process baked it
    full = size * supersample
    positions, normals = vertex_attributes(inputs)
    out = []
    for az, el in views:
        cam = camera(inputs.mesh.center, inputs.mesh.radius, az, el)
        d = pixel_directions(cam, full).reshape(-1, 3)
        o = np.broadcast_to(scene.frame(cam.eye[None]), d.shape)
        hits = scene.first_hits(o, d)
        ok = hits.face >= 0
        corners = inputs.atlas.faces[hits.face[ok]]
        uv = np.einsum("nk,nkd->nd", hits.bary[ok], inputs.atlas.uv[corners])
        F = np.zeros(len(d))
        if inputs.maps is None:
            assert inputs.vertex_F is not None  # per-vertex inputs carry F at the vertices
            F[ok] = np.einsum("nk,nk->n", hits.bary[ok], inputs.vertex_F[corners])
        else:
            F[ok] = sample_map(inputs.maps.F, uv)
        n = np.einsum("nk,nkd->nd", hits.bary[ok], normals[corners])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        p = np.einsum("nk,nkd->nd", hits.bary[ok], positions[corners])
        n[np.einsum("nd,nd->n", n, cam.eye - p) < 0] *= -1
        shaded = np.zeros(len(d))
        shaded[ok] = F[ok] * (KEY_AMBIENT + (1 - KEY_AMBIENT) * np.maximum(n @ key_light(cam), 0.0))
        lit = None
        if chain is not None and inputs.latlong is not None:
            res = inputs.latlong.shape[0]
            col = np.clip((uv[:, 0] * res).astype(np.int64), 0, res - 1)  # GL_NEAREST
            row = np.clip(((1 - uv[:, 1]) * res).astype(np.int64), 0, res - 1)
            ll = inputs.latlong[row, col, :3].astype(np.float64)
            level = np.maximum(len(chain.levels) - 1 + ll[:, 2], 0.0)
            lit = np.zeros((len(d), 3))
            lit[ok] = F[ok, None] * lookup(chain, ll[:, :2], level)
            lit = _downsample(lit.reshape(full, full, 3), supersample)
        out.append(Render(_downsample(F.reshape(full, full), supersample),
                          _downsample(shaded.reshape(full, full), supersample),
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
