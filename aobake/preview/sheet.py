"""Contact sheets of a bake folder: the model from three views, shaded by F alone and lit by an
environment map (F x env(B, level(F)), the README's GLSL), next to the F and B maps."""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass

import numpy as np

from ..atlas import Atlas
from ..env.chain import EnvChain, prefilter
from ..env.envfile import load_env
from ..env.latlong import LATLONG_CHANNELS, bilinear, direction_to_uv, latlong_channels, luminance, srgb
from ..errors import InputError, OutputError
from ..exchange.bakeread import read_ao_exr, read_bake, read_obj_atlas, read_vertex_bake
from ..exchange.images import pixels_of, read_image, resize, write_png8
from ..exchange.manifest import read_manifest
from ..maps import Maps
from ..mesh import Mesh
from ..progress import NULL_PROGRESS
from .views import PANEL, VIEWS, PreviewInputs, camera, pixel_directions, render

BACKGROUND = 0.32  # gray behind the F views (F = 1 is white, the darkest creases near black)

log = logging.getLogger("aobake")


LABEL_HEIGHT = 22


@dataclass(frozen=True)
class Row:
    """One row of a sheet: a label and what it shows."""

    label: str
    inputs: PreviewInputs


KEYFRAME_MAP = re.compile(r"^(?P<name>.+)_k(?P<index>\d{3})$")


def bakes_in(outdir: str) -> dict[str, str]:
    """{NAME: kind} of the bakes in a folder: 'maps' (NAME_ao.exr), 'keyframes' (NAME_keyframes.json)
    or 'per-vertex' (NAME.ply); a keyframe set's own NAME_kNNN maps are not listed apart."""
    if not os.path.isdir(outdir):
        raise InputError(f"{outdir}: no such folder")
    files = [f for f in os.listdir(outdir) if ".tmp-" not in f]
    found = {f[: -len("_keyframes.json")]: "keyframes" for f in files if f.endswith("_keyframes.json")}
    for f in files:
        if f.endswith("_ao.exr") and not f.endswith("_gl_ao.exr"):
            stem = f[: -len("_ao.exr")]
            key = KEYFRAME_MAP.match(stem)
            if not (key and key["name"] in found):
                found.setdefault(stem, "maps")
        elif f.endswith(".ply") and f"{f[:-4]}_manifest.json" in files:
            found.setdefault(f[:-4], "per-vertex")
    return dict(sorted(found.items()))


def find_bake(outdir: str, name: str | None = None) -> tuple[str, str]:
    """(NAME, kind) of the bake to show: `name`, or the folder's only bake (InputError otherwise).
    NAME_kNNN of a keyframe set is that one keyframe ('keyframe')."""
    found = bakes_in(outdir)
    if name is not None:
        if name in found:
            return name, found[name]
        key = KEYFRAME_MAP.match(name)
        if key and found.get(key["name"]) == "keyframes" and os.path.isfile(os.path.join(outdir, f"{name}_ao.exr")):
            return name, "keyframe"
        raise InputError(f"{outdir}: no bake named {name!r} here"
                         + (f" (bakes: {', '.join(found)})" if found else ""))
    if not found:
        raise InputError(f"{outdir}: no bake in this folder (no NAME_ao.exr, NAME_keyframes.json or NAME.ply; "
                         "bake into it first)")
    if len(found) > 1:
        raise InputError(f"{outdir}: several bakes ({', '.join(found)}); pass one with --name")
    return next(iter(found.items()))


def map_inputs(outdir: str, name: str, mesh, atlas, ao_path: str, latlong_path: str | None,
               weighting: str) -> PreviewInputs:
    """PreviewInputs of one set of maps on a mesh and atlas read before."""
    view = read_ao_exr(ao_path)
    if latlong_path and os.path.isfile(latlong_path):
        latlong, names = read_image(latlong_path)
        if tuple(names[:3]) != LATLONG_CHANNELS[:3] or latlong.shape[:2] != view.F.shape:
            raise InputError(f"{latlong_path}: not this bake's lat-long map (channels {', '.join(names)}, "
                             f"{latlong.shape[1]} x {latlong.shape[0]})")
    else:
        latlong = latlong_channels(view, weighting)
    return PreviewInputs(name, mesh, atlas, view, latlong)


def read_inputs(outdir: str, name: str | None = None) -> PreviewInputs:
    """The (first) row's inputs of a bake folder: its maps, mesh and lat-long map."""
    return read_rows(outdir, name)[1][0].inputs


def read_rows(outdir: str, name: str | None = None, poser=None) -> tuple[str, list[Row], str]:
    """(NAME, rows, kind) of a bake folder: one row for a bake, RT and GL rows for --method both,
    a row per keyframe for bake-anim, the per-vertex values for --per-vertex.

    poser : for keyframes, a callable time -> (positions, normals) of NAME.obj's vertices at that
        pose (the CLI builds it from the animation); None shows every keyframe on the rest pose.
    """
    name, kind = find_bake(outdir, name)
    if kind == "per-vertex":
        mesh, F, _ = read_vertex_bake(os.path.join(outdir, f"{name}.ply"))
        atlas = Atlas(np.arange(len(mesh.vertices)), mesh.faces, np.zeros((len(mesh.vertices), 2)), "mesh")
        return name, [Row("per vertex", PreviewInputs(name, mesh, atlas, None, None, F))], kind
    if kind in ("keyframes", "keyframe"):
        return keyframe_rows(outdir, name, kind, poser)
    view = read_bake(os.path.join(outdir, f"{name}_ao.exr"))
    mesh, atlas = read_obj_atlas(os.path.join(outdir, f"{view.name}.obj"))
    rows: list[Row] = []
    for prefix in ("", "gl_"):
        ao = os.path.join(outdir, f"{name}_{prefix}ao.exr")
        if prefix and not os.path.isfile(ao):
            continue
        inputs = map_inputs(outdir, name, mesh, atlas, ao, os.path.join(outdir, f"{name}_{prefix}latlong.exr"),
                            view.weighting)
        rows.append(Row("gl" if prefix else ("rt" if len(rows) == 0 and _has_gl(outdir, name) else ""), inputs))
    return name, rows, kind


def _has_gl(outdir: str, name: str) -> bool:
    return os.path.isfile(os.path.join(outdir, f"{name}_gl_ao.exr"))


def keyframe_rows(outdir: str, name: str, kind: str, poser) -> tuple[str, list[Row], str]:
    """A row per keyframe of NAME_keyframes.json (or the one keyframe NAME_kNNN), posed by `poser`."""
    base, only = name, None
    key = KEYFRAME_MAP.match(name)
    if kind == "keyframe" and key is not None:
        base, only = key["name"], int(key["index"])
    manifest_path = os.path.join(outdir, f"{base}_keyframes.json")
    try:
        manifest = read_manifest(manifest_path)
        entries = [(int(k["index"]), float(k["time"]), k["files"], k.get("reused_from")) for k in manifest["keyframes"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{manifest_path}: not a keyframes manifest ({exc})") from None
    mesh, atlas = read_obj_atlas(os.path.join(outdir, f"{base}.obj"))
    weighting = manifest.get("settings", {}).get("weighting", "cosine")
    rows = []
    for index, t, files, reused in entries:
        if only is not None and index != only:
            continue
        posed = mesh
        if poser is not None:
            vertices, normals = poser(t)
            posed = Mesh(vertices, mesh.faces, normals, mesh.uv, mesh.sources)
        inputs = map_inputs(outdir, base, posed, atlas, os.path.join(outdir, files["ao_exr"]),
                            os.path.join(outdir, files["latlong_exr"]) if "latlong_exr" in files else None, weighting)
        note = f" = k{reused:03d}" if reused is not None else ""
        rows.append(Row(f"k{index:03d} t={t:.3g}s{note}" + ("" if poser is not None else " (rest pose)"), inputs))
    return base if only is None else name, rows, kind


def exposure_scale(renders: list, exposure: float = 0.0) -> float:
    """Linear scale that puts the lit model's 98th-percentile luminance at 1, times 2^exposure."""
    values = np.concatenate([luminance(r.lit[r.coverage > 0.99]) for r in renders if r.lit is not None])
    peak = float(np.percentile(values, 98)) if values.size else 1.0
    return (2.0**exposure) / peak if peak > 0 else 1.0


def view_panels(renders: list, chain: EnvChain | None, views, scale: float) -> tuple[list, list]:
    """(size, size, 3) display panels: F x key light over gray, shown without a display encoding
    (gray value = F at a lit face, as NAME_F.png looks: gamma would lift F = 0.9 to 0.95 and
    flatten the creases), and the lit views over the environment, sRGB-encoded at one exposure."""
    f_panels: list[np.ndarray] = []
    lit_panels: list[np.ndarray] = []
    for r in renders:
        a = r.coverage[..., None]
        f_panels.append(np.clip(r.shaded[..., None] * a + BACKGROUND * (1 - a), 0.0, 1.0) * np.ones(3))
    if chain is None or any(r.lit is None for r in renders):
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


def sheet(rows: list, chain: EnvChain | None, env_name: str | None, views=VIEWS, exposure: float = 0.0) -> np.ndarray:
    """(h, w, 3) sheet of `rows` [(Row, renders)]: per row, the F views (F x key light) and the F
    map; under them (with an environment) the lit views and the B map; without one, the B map
    closes the row. Per-vertex rows have no maps. One exposure for every lit view."""
    size = rows[0][1][0].F.shape[0]
    lit_renders = [r for _, renders in rows for r in renders if r.lit is not None]
    scale = exposure_scale(lit_renders, exposure) if chain is not None and lit_renders else 1.0
    names = [f"az {az:g}, el {el:g}" for az, el in views]
    lines_of_panels = []
    for row, renders in rows:
        f_panels, lit_panels = view_panels(renders, chain, views, scale)
        maps = map_panels(row.inputs.maps, size) if row.inputs.maps is not None else None
        first = (f"{row.label}: " if row.label else "") + "F x key light"
        line = [labelled(p, first if k == 0 else n) for k, (p, n) in enumerate(zip(f_panels, names))]
        if maps is not None:
            line.append(labelled(maps[0], "F map"))
        if lit_panels:
            lines_of_panels.append(line)
            line = [labelled(p, f"F x env(B, level(F))   {env_name}") for p in lit_panels]
            if maps is not None:
                line.append(labelled(maps[1], "B map (0.5 + 0.5 B)"))
        elif maps is not None:
            line.append(labelled(maps[1], "B map (0.5 + 0.5 B)"))
        lines_of_panels.append(line)
    width = max(len(r) for r in lines_of_panels)
    gap = np.full((LABEL_HEIGHT + size, 4, 3), 0.08)
    lines = []
    for r in lines_of_panels:
        r = r + [np.full_like(r[0], 0.08)] * (width - len(r))
        lines.append(np.concatenate([x for p in r for x in (p, gap)][:-1], axis=1))
        lines.append(np.full((4, lines[-1].shape[1], 3), 0.08))
    return np.concatenate(lines[:-1], axis=0)


def render_rows(rows: list, chain: EnvChain | None, size: int, progress=NULL_PROGRESS) -> tuple[list, str]:
    """[(Row, renders)] and the renderer's name; per-vertex rows are not lit (no lat-long map)."""
    out, backend = [], ""
    progress.start("preview", len(rows), "rows")
    for row in rows:
        renders, backend = render(row.inputs, chain if row.inputs.latlong is not None else None, size)
        out.append((row, renders))
        progress.advance(1)
    progress.finish()
    return out, backend


def write_image(path: str, rows: list, env_path: str | None = None, size: int = PANEL, exposure: float = 0.0,
                progress=NULL_PROGRESS) -> str:
    """Render `rows` (with the environment at env_path, if any) and write the sheet PNG; returns
    the renderer's name."""
    if not path.lower().endswith(".png"):
        raise OutputError(f"{path}: the contact sheet is a PNG; name it .png")
    chain = prefilter(load_env(env_path), progress=progress) if env_path else None
    if chain is not None and all(row.inputs.latlong is None for row in rows):
        log.warning("preview: per-vertex bakes have no lat-long map; --env adds no lit views")
    rendered, backend = render_rows(rows, chain, size, progress)
    env_name = os.path.splitext(os.path.basename(env_path))[0] if env_path else None
    write_png8(path, sheet(rendered, chain, env_name, exposure=exposure))
    return backend


def write_sheet(outdir: str, path: str, env_path: str | None = None, name: str | None = None,
                size: int = PANEL, exposure: float = 0.0, poser=None, progress=NULL_PROGRESS) -> dict:
    """Read a bake folder (any kind: read_rows), render its views and write the contact sheet PNG.

    Returns {'path', 'renderer', 'name', 'kind', 'rows'}. Everything is read and rendered before
    anything is written.
    """
    if not path.lower().endswith(".png"):
        raise OutputError(f"{path}: the contact sheet is a PNG; name it .png")
    name, rows, kind = read_rows(outdir, name, poser)
    backend = write_image(path, rows, env_path, size, exposure, progress)
    return {"path": path, "renderer": backend, "name": name, "kind": kind, "rows": len(rows)}
