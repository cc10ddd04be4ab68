"""Contact sheets of a bake: the model from a few views, shaded by F alone and lit by an
environment map (F x env(B, level(F)), the README's GLSL), next to the F and B maps.

Rendered offscreen with moderngl through gl/context.py (EGL: a GPU, or Mesa llvmpipe on the
CPU). Where no GL context can be made the same pictures are ray cast with Embree, pixel for
pixel the same arithmetic (render_views_cpu), so a sheet can always be drawn.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass

import numpy as np

from . import envmap as em
from .errors import BackendUnavailable, InputError, OutputError
from .maps import Maps
from .mesh import Mesh
from .unwrap import Atlas

log = logging.getLogger("aobake")

VIEWS = ((30.0, 20.0), (150.0, 25.0), (-90.0, 40.0))  # (azimuth, elevation) degrees; azimuth 0 looks from +z
FOV_DEG = 35.0
PANEL = 320
SUPERSAMPLE = 2  # render 2 x 2 pixels per sheet pixel: silhouettes are antialiased by averaging
BACKGROUND = 0.32  # gray behind the F views (F = 1 is white, the darkest creases near black)
LABEL_HEIGHT = 22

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
uniform sampler2D env;          // prefiltered lat-long chain (envmap.prefilter), repeat in s, clamp in t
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


def find_ao(outdir: str) -> str:
    """The one NAME_ao.exr of an output folder (InputError when there is none or several)."""
    if not os.path.isdir(outdir):
        raise InputError(f"{outdir}: no such folder")
    names = sorted(f for f in os.listdir(outdir) if f.endswith("_ao.exr") and not f.endswith("_gl_ao.exr")
                   and ".tmp-" not in f)
    if not names:
        raise InputError(f"{outdir}: no NAME_ao.exr in this folder (bake into it first)")
    if len(names) > 1:
        raise InputError(f"{outdir}: several bakes ({', '.join(names)}); pass one with --name")
    return os.path.join(outdir, names[0])


def read_inputs(outdir: str, name: str | None = None) -> PreviewInputs:
    """Read NAME_ao.exr, NAME.obj and NAME_latlong.exr (computed from the maps when absent)."""
    from .envref import read_bake, read_obj_atlas
    from .images import read_image

    ao = os.path.join(outdir, f"{name}_ao.exr") if name else find_ao(outdir)
    view = read_bake(ao)
    mesh, atlas = read_obj_atlas(os.path.join(outdir, f"{view.name}.obj"))
    ll_path = os.path.join(outdir, f"{view.name}_latlong.exr")
    if os.path.isfile(ll_path):
        latlong, names = read_image(ll_path)
        if tuple(names[:3]) != em.LATLONG_CHANNELS[:3] or latlong.shape[:2] != view.maps.F.shape:
            raise InputError(f"{ll_path}: not this bake's lat-long map (channels {', '.join(names)}, "
                             f"{latlong.shape[1]} x {latlong.shape[0]})")
    else:
        latlong = em.latlong_channels(view.maps, view.weighting)
    return PreviewInputs(view.name, mesh, atlas, view.maps, latlong)


# --- cameras ----------------------------------------------------------------------------------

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


# --- renderers --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Render:
    """One view: F (size, size), lit radiance (size, size, 3) or None, coverage (size, size) float."""

    F: np.ndarray
    lit: np.ndarray | None
    coverage: np.ndarray


def render_views(inputs: PreviewInputs, chain: em.EnvChain | None, size: int = PANEL, views=VIEWS,
                 supersample: int = SUPERSAMPLE, ctx=None) -> list[Render]:
    """Render every view offscreen with moderngl (ctx from gl/context.py unless given)."""
    from .gl.context import check, get_context, rest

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


def _upload_textures(ctx, inputs: PreviewInputs, chain: em.EnvChain | None) -> dict:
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


def render_views_cpu(inputs: PreviewInputs, chain: em.EnvChain | None, size: int = PANEL, views=VIEWS,
                     supersample: int = SUPERSAMPLE) -> list[Render]:
    """The same views ray cast with Embree: the fragment shader's arithmetic in numpy."""
    from .preview import bilinear as uv_bilinear
    from .trace import OcclusionScene

    scene = OcclusionScene(inputs.mesh)
    full = size * supersample
    res = inputs.maps.resolution
    out = []
    for az, el in views:
        cam = camera(inputs.mesh.center, inputs.mesh.radius, az, el)
        d = pixel_directions(cam, full).reshape(-1, 3)
        o = np.broadcast_to(cam.eye - scene.center, d.shape)
        hit = scene.scene.run(o.astype(np.float32), d.astype(np.float32), output=1)
        prim = np.asarray(hit["primID"])
        ok = prim >= 0
        bary = np.column_stack([1 - hit["u"][ok] - hit["v"][ok], hit["u"][ok], hit["v"][ok]])
        uv = np.einsum("nk,nkd->nd", bary, inputs.atlas.uv[inputs.atlas.faces[prim[ok]]])
        F = np.zeros(len(d))
        F[ok] = uv_bilinear(inputs.maps.F, uv)
        lit = None
        if chain is not None:
            col = np.clip((uv[:, 0] * res).astype(np.int64), 0, res - 1)  # GL_NEAREST
            row = np.clip(((1 - uv[:, 1]) * res).astype(np.int64), 0, res - 1)
            ll = inputs.latlong[row, col, :3].astype(np.float64)
            level = np.maximum(len(chain.levels) - 1 + ll[:, 2], 0.0)
            lit = np.zeros((len(d), 3))
            lit[ok] = F[ok, None] * em.lookup(chain, ll[:, :2], level)
            lit = _downsample(lit.reshape(full, full, 3), supersample)
        out.append(Render(_downsample(F.reshape(full, full), supersample),
                          lit, _downsample(ok.reshape(full, full).astype(np.float64), supersample)))
    return out


def render(inputs: PreviewInputs, chain: em.EnvChain | None, size: int = PANEL, views=VIEWS) -> tuple[list, str]:
    """(renders, 'gl: RENDERER' or 'embree') by GL when a context can be made, else by Embree."""
    try:
        from .gl.context import get_context, renderer

        ctx = get_context()
        return render_views(inputs, chain, size, views, ctx=ctx), f"gl: {renderer(ctx)}"
    except BackendUnavailable as exc:
        log.warning("preview: %s; ray casting with Embree instead", exc)
        return render_views_cpu(inputs, chain, size, views), "embree"


# --- the sheet --------------------------------------------------------------------------------

def exposure_scale(renders: list, exposure: float = 0.0) -> float:
    """Linear scale that puts the lit model's 98th-percentile luminance at 1, times 2^exposure."""
    values = np.concatenate([em.luminance(r.lit[r.coverage > 0.99]) for r in renders if r.lit is not None])
    peak = float(np.percentile(values, 98)) if values.size else 1.0
    return (2.0**exposure) / peak if peak > 0 else 1.0


def view_panels(renders: list, chain: em.EnvChain | None, views, scale: float) -> tuple[list, list]:
    """(size, size, 3) display panels: F over gray, shown as F itself (gray value = F, as NAME_F.png
    looks: a display encoding would lift F = 0.9 to 0.95 and flatten the creases), and the lit
    views over the environment, sRGB-encoded at one exposure."""
    f_panels, lit_panels = [], []
    for r in renders:
        a = r.coverage[..., None]
        f_panels.append(np.clip(r.F[..., None] * a + BACKGROUND * (1 - a), 0.0, 1.0) * np.ones(3))
    if chain is None:
        return f_panels, lit_panels
    # dummy mesh radius: backgrounds only need directions, which do not depend on distance
    for r, (az, el) in zip(renders, views):
        size = r.F.shape[0]
        d = pixel_directions(camera(np.zeros(3), 1.0, az, el), size).reshape(-1, 3)
        sky = em.bilinear(chain.levels[0], em.direction_to_uv(d)).reshape(size, size, 3)
        a = r.coverage[..., None]
        lit_panels.append(em.srgb(scale * (r.lit * a + sky * (1 - a))))
    return f_panels, lit_panels


def map_panels(maps: Maps, size: int) -> list:
    """The F map (gray value = F, like the views) and the B map (0.5 + 0.5 B), resized to size."""
    from .envmap import resize

    F = np.clip(np.repeat(maps.F[..., None], 3, axis=-1), 0.0, 1.0)
    B = np.clip(0.5 + 0.5 * maps.B, 0.0, 1.0)
    return [resize(np.ascontiguousarray(m, dtype=np.float32), size, size) for m in (F, B)]


def labelled(panel: np.ndarray, text: str) -> np.ndarray:
    """The panel with a strip of text above it."""
    import OpenImageIO as oiio

    h, w = panel.shape[:2]
    strip = oiio.ImageBuf(oiio.ImageSpec(w, LABEL_HEIGHT, 3, "float"))
    oiio.ImageBufAlgo.fill(strip, (0.08, 0.08, 0.08))
    if not oiio.ImageBufAlgo.render_text(strip, 6, LABEL_HEIGHT - 6, text, 15, textcolor=(0.92, 0.92, 0.92)):
        log.warning("preview: cannot draw labels (%s)", strip.geterror() or oiio.geterror())
    return np.concatenate([strip.get_pixels(oiio.FLOAT).reshape(LABEL_HEIGHT, w, 3), panel], axis=0)


def sheet(inputs: PreviewInputs, renders: list, chain: em.EnvChain | None, env_name: str | None,
          views=VIEWS, exposure: float = 0.0) -> np.ndarray:
    """(h, w, 3) sRGB sheet: a row of F views and the F map; under it (with an environment) the
    lit views and the B map; without one, the B map closes the first row."""
    size = renders[0].F.shape[0]
    scale = exposure_scale(renders, exposure) if chain is not None else 1.0
    f_panels, lit_panels = view_panels(renders, chain, views, scale)
    f_map, b_map = map_panels(inputs.maps, size)
    names = [f"az {az:g}, el {el:g}" for az, el in views]
    gap = np.full((LABEL_HEIGHT + size, 4, 3), 0.08)
    rows = [[labelled(p, f"F   {n}") for p, n in zip(f_panels, names)] + [labelled(f_map, "F map")]]
    if chain is not None:
        rows.append([labelled(p, f"F x env(B, level(F))   {env_name}") for p in lit_panels]
                    + [labelled(b_map, "B map (0.5 + 0.5 B)")])
    else:
        rows[0].append(labelled(b_map, "B map (0.5 + 0.5 B)"))
    width = max(len(r) for r in rows)
    lines = []
    for r in rows:
        r = r + [np.full_like(r[0], 0.08)] * (width - len(r))
        lines.append(np.concatenate([x for p in r for x in (p, gap)][:-1], axis=1))
        lines.append(np.full((4, lines[-1].shape[1], 3), 0.08))
    return np.concatenate(lines[:-1], axis=0)


def write_sheet(outdir: str, path: str, env_path: str | None = None, name: str | None = None,
                size: int = PANEL, exposure: float = 0.0) -> dict:
    """Read a bake's folder, render its views and write the contact sheet PNG at `path`.

    Returns {'path', 'renderer', 'name'}. Everything is read and rendered before anything is written.
    """
    from .images import write_png8

    if not path.lower().endswith(".png"):
        raise OutputError(f"{path}: the contact sheet is a PNG; name it .png")
    inputs = read_inputs(outdir, name)
    chain = em.prefilter(em.load_env(env_path)) if env_path else None
    renders, backend = render(inputs, chain, size)
    env_name = os.path.splitext(os.path.basename(env_path))[0] if env_path else None
    image = sheet(inputs, renders, chain, env_name, exposure=exposure)
    write_png8(path, image)
    return {"path": path, "renderer": backend, "name": inputs.name}
