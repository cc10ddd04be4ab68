"""Contact sheets of a bake folder: the model from three views, shaded by F alone and lit by an
environment map (F x env(B, level(F)), the README's GLSL), next to the F and B maps."""

from __future__ import annotations

import logging
import os

import numpy as np

from ..env.chain import EnvChain, prefilter
from ..env.envfile import load_env
from ..env.latlong import LATLONG_CHANNELS, bilinear, direction_to_uv, latlong_channels, luminance, srgb
from ..errors import InputError, OutputError
from ..exchange.bakedir import read_bake, read_obj_atlas
from ..exchange.images import pixels_of, read_image, resize, write_png8
from ..maps import Maps
from .views import PANEL, VIEWS, PreviewInputs, camera, pixel_directions, render

BACKGROUND = 0.32  # gray behind the F views (F = 1 is white, the darkest creases near black)

log = logging.getLogger("aobake")


LABEL_HEIGHT = 22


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
    ao = os.path.join(outdir, f"{name}_ao.exr") if name else find_ao(outdir)
    view = read_bake(ao)
    mesh, atlas = read_obj_atlas(os.path.join(outdir, f"{view.name}.obj"))
    ll_path = os.path.join(outdir, f"{view.name}_latlong.exr")
    if os.path.isfile(ll_path):
        latlong, names = read_image(ll_path)
        if tuple(names[:3]) != LATLONG_CHANNELS[:3] or latlong.shape[:2] != view.maps.F.shape:
            raise InputError(f"{ll_path}: not this bake's lat-long map (channels {', '.join(names)}, "
                             f"{latlong.shape[1]} x {latlong.shape[0]})")
    else:
        latlong = latlong_channels(view.maps, view.weighting)
    return PreviewInputs(view.name, mesh, atlas, view.maps, latlong)


def exposure_scale(renders: list, exposure: float = 0.0) -> float:
    """Linear scale that puts the lit model's 98th-percentile luminance at 1, times 2^exposure."""
    values = np.concatenate([luminance(r.lit[r.coverage > 0.99]) for r in renders if r.lit is not None])
    peak = float(np.percentile(values, 98)) if values.size else 1.0
    return (2.0**exposure) / peak if peak > 0 else 1.0


def view_panels(renders: list, chain: EnvChain | None, views, scale: float) -> tuple[list, list]:
    """(size, size, 3) display panels: F over gray, shown as F itself (gray value = F, as NAME_F.png
    looks: a display encoding would lift F = 0.9 to 0.95 and flatten the creases), and the lit
    views over the environment, sRGB-encoded at one exposure."""
    f_panels: list[np.ndarray] = []
    lit_panels: list[np.ndarray] = []
    for r in renders:
        a = r.coverage[..., None]
        f_panels.append(np.clip(r.F[..., None] * a + BACKGROUND * (1 - a), 0.0, 1.0) * np.ones(3))
    if chain is None:
        return f_panels, lit_panels
    # dummy mesh radius: backgrounds only need directions, which do not depend on distance
    for r, (az, el) in zip(renders, views):
        size = r.F.shape[0]
        d = pixel_directions(camera(np.zeros(3), 1.0, az, el), size).reshape(-1, 3)
        sky = bilinear(chain.levels[0], direction_to_uv(d)).reshape(size, size, 3)
        a = r.coverage[..., None]
        lit_panels.append(srgb(scale * (r.lit * a + sky * (1 - a))))
    return f_panels, lit_panels


def map_panels(maps: Maps, size: int) -> list:
    """The F map (gray value = F, like the views) and the B map (0.5 + 0.5 B), resized to size."""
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
    return np.concatenate([pixels_of(strip).reshape(LABEL_HEIGHT, w, 3), panel], axis=0)


def sheet(inputs: PreviewInputs, renders: list, chain: EnvChain | None, env_name: str | None,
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
    if not path.lower().endswith(".png"):
        raise OutputError(f"{path}: the contact sheet is a PNG; name it .png")
    inputs = read_inputs(outdir, name)
    chain = prefilter(load_env(env_path)) if env_path else None
    renders, backend = render(inputs, chain, size)
    env_name = os.path.splitext(os.path.basename(env_path))[0] if env_path else None
    image = sheet(inputs, renders, chain, env_name, exposure=exposure)
    write_png8(path, image)
    return {"path": path, "renderer": backend, "name": inputs.name}
