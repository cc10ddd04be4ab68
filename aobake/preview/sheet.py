"""Contact sheets of a bake folder: the model from three views, shaded by F alone and lit by an
environment map (F x env(B, level(F)), the environment-lighting guide's GLSL), next to the F and B maps."""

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
from ..exchange.bakeread import (
    read_ao_maps,
    read_bake,
    read_obj_atlas,
    read_set_maps,
    read_vertex_bake,
    set_ao_files,
    texture_sets_of,
)
from ..exchange.images import read_image, resize, write_png8
from ..exchange.manifest import read_manifest
from ..maps import Maps
from ..mesh import Mesh
from ..progress import NULL_PROGRESS
from .frames import belongs_to, frame_entries, frame_sets, framed_files, keyframes_of, lookup, read_tangent, set_kind
from .grid import grid
from .views import PANEL, VIEWS, PreviewInputs, camera, pixel_directions, render

BACKGROUND = 0.32  # gray behind the F views (F = 1 is white, the darkest creases near black)

log = logging.getLogger("aobake")


@dataclass(frozen=True)
class Row:
    """One row of a sheet: a label and what it shows.

    tangent : (R, R, 3) tangent-space B (NAME_Bt.exr) shown in place of B's map for bakes made
        with --bent-space tangent (which write no object-space B picture); None otherwise.
    """

    label: str
    inputs: PreviewInputs
    tangent: np.ndarray | None = None


KEYFRAME_MAP = re.compile(r"^(?P<name>.+)_k(?P<index>\d{3})$")


UDIM_AO = re.compile(r"^(?P<name>.+)_ao\.1\d{3}\.exr$")


def bakes_in(outdir: str) -> dict[str, str]:
    """{NAME: kind} of the bakes in a folder: 'maps' (NAME_ao.exr), 'keyframes' (NAME_keyframes.json),
    'per-vertex' (NAME.ply), 'frames' or 'frame' (`interpolate`'s STEM_frames.json), 'sets' (a
    texture-set bake: NAME_manifest.json's texture_sets, NAME.obj, NAME_SET_ao.exr); a keyframe
    set's own NAME_kNNN maps, and frames interpolated from a keyframe set of this folder, are not
    listed apart."""
    if not os.path.isdir(outdir):
        raise InputError(f"{outdir}: no such folder")
    files = [f for f in os.listdir(outdir) if ".tmp-" not in f]
    found = {f[: -len("_keyframes.json")]: "keyframes" for f in files if f.endswith("_keyframes.json")}
    sets = frame_sets(outdir, files)
    framed = framed_files(sets)
    for stem, m in sets.items():
        if not belongs_to(outdir, m, set(found)):
            found.setdefault(stem, set_kind(m))
    set_maps: set[str] = set()  # a texture-set bake's NAME_SET_ao.exr: shown as the bake NAME
    for f in files:
        stem = f[: -len("_manifest.json")]
        if f.endswith("_manifest.json") and f"{stem}.obj" in files and (entries := texture_sets_of(outdir, stem)):
            found.setdefault(stem, "sets")
            set_maps.update(f for e in entries for _, f in set_ao_files(stem, e))
    for f in files:
        if f in framed or f in set_maps:
            continue
        tile = UDIM_AO.match(f)  # a UDIM tile set: NAME_ao.1001.exr, ...
        if (f.endswith("_ao.exr") and not f.endswith("_gl_ao.exr")) or tile:
            stem = tile["name"] if tile else f[: -len("_ao.exr")]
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
        frame = lookup(outdir, frame_sets(outdir, os.listdir(outdir)), name)
        if frame is not None:
            return name, frame[0]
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
    """PreviewInputs of one set of maps on a mesh and atlas read before (a UDIM tile set as one
    mosaic, the atlas's UVs moved onto it: bakeread.read_ao_maps)."""
    view, mosaic = read_ao_maps(ao_path)
    if mosaic is not None:
        atlas = mosaic.atlas(atlas)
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
    if kind in ("frame", "frames"):
        return frame_rows(outdir, name, poser)
    if kind == "sets":  # one mosaic of the sets' maps, each face's UVs moved onto its set's slot
        mesh, atlas = read_obj_atlas(os.path.join(outdir, f"{name}.obj"))
        maps, atlas = read_set_maps(outdir, name, mesh, atlas)
        weighting = read_manifest(os.path.join(outdir, f"{name}_manifest.json")).get("settings", {}).get("weighting")
        latlong = latlong_channels(maps, weighting or "cosine")
        return name, [Row("texture sets", PreviewInputs(name, mesh, atlas, maps, latlong))], kind
    view = read_bake(os.path.join(outdir, f"{name}_ao.exr"))
    mesh, atlas = read_obj_atlas(os.path.join(outdir, f"{view.name}.obj"))
    bt_path = os.path.join(outdir, f"{name}_Bt.exr")
    tangent = view.settings.get("bent_space") == "tangent" and os.path.isfile(bt_path)
    rows: list[Row] = []
    for prefix in ("", "gl_"):
        ao = os.path.join(outdir, f"{name}_{prefix}ao.exr")
        if prefix and not os.path.isfile(ao):
            continue
        inputs = map_inputs(outdir, name, mesh, atlas, ao, os.path.join(outdir, f"{name}_{prefix}latlong.exr"),
                            view.weighting)
        bt = read_tangent(bt_path, view_shape(inputs)) if tangent and not prefix else None
        rows.append(Row("gl" if prefix else ("rt" if len(rows) == 0 and _has_gl(outdir, name) else ""), inputs, bt))
    return name, rows, kind


def view_shape(inputs: PreviewInputs) -> tuple:
    """(R, R) of a row's maps."""
    assert inputs.maps is not None  # map rows (not per-vertex ones) have maps
    return inputs.maps.F.shape


def keyframes_source(outdir: str, name: str, kind: str) -> tuple[str, str] | None:
    """(NAME_keyframes.json, NAME.obj) behind a keyframe, keyframe set or interpolated frames
    (what poses them), or None for other bakes."""
    if kind in ("keyframes", "keyframe"):
        key = KEYFRAME_MAP.match(name)
        base = key["name"] if kind == "keyframe" and key is not None else name
        return os.path.join(outdir, f"{base}_keyframes.json"), os.path.join(outdir, f"{base}.obj")
    if kind in ("frame", "frames"):
        found = lookup(outdir, frame_sets(outdir, os.listdir(outdir)), name)
        return keyframes_of(found[1]) if found is not None else None
    return None


def posed(mesh: Mesh, poser, t: float) -> Mesh:
    """`mesh` at the pose of time t (itself without a poser)."""
    if poser is None:
        return mesh
    vertices, normals = poser(t)
    return Mesh(vertices, mesh.faces, normals, mesh.uv, mesh.sources)


def frame_rows(outdir: str, name: str, poser) -> tuple[str, list[Row], str]:
    """A row per interpolated frame NAME names (at most a strip's), on the keyframes' mesh."""
    kind, _, obj, settings, entries = frame_entries(outdir, name)
    mesh, atlas = read_obj_atlas(obj)
    rows = []
    for label, t, ao, bt in entries:
        inputs = map_inputs(outdir, name, posed(mesh, poser, t), atlas, ao, None, settings.get("weighting", "cosine"))
        tangent = read_tangent(bt, view_shape(inputs)) if bt is not None else None
        rows.append(Row(label + ("" if poser is not None else " (rest pose)"), inputs, tangent))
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
    tangent = manifest.get("settings", {}).get("bent_space") == "tangent"
    rows = []
    for index, t, files, reused in entries:
        if only is not None and index != only:
            continue
        inputs = map_inputs(outdir, base, posed(mesh, poser, t), atlas, os.path.join(outdir, files["ao_exr"]),
                            os.path.join(outdir, files["latlong_exr"]) if "latlong_exr" in files else None, weighting)
        bt = read_tangent(os.path.join(outdir, files["Bt_exr"]), view_shape(inputs)) \
            if tangent and "Bt_exr" in files else None
        note = f" = k{reused:03d}" if reused is not None else ""
        rows.append(Row(f"k{index:03d} t={t:.3g}s{note}" + ("" if poser is not None else " (rest pose)"), inputs, bt))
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


def map_panels(maps: Maps, size: int, tangent: np.ndarray | None = None) -> list:
    """The F map (gray value = F, like the views) and the B map (0.5 + 0.5 B; of `tangent`, the
    tangent-space Bt, where given), resized to size."""
    F = np.clip(np.repeat(maps.F[..., None], 3, axis=-1), 0.0, 1.0)
    B = np.clip(0.5 + 0.5 * (maps.B if tangent is None else tangent), 0.0, 1.0)
    return [resize(np.ascontiguousarray(m, dtype=np.float32), size, size) for m in (F, B)]


LIT = "F x env(B, level(F))"


def _joined(*parts: str) -> str:
    return "\n".join(p for p in parts if p)


def map_labels(tangent: bool) -> list[str]:
    return ["F map", "Bt map (tangent space, 0.5 + 0.5 Bt)" if tangent else "B map (0.5 + 0.5 B)"]


def sheet(rows: list, chain: EnvChain | None, env_name: str | None, views=VIEWS, exposure: float = 0.0) -> np.ndarray:
    """(h, w, 3) sheet of `rows` [(Row, renders)]: columns are the views, then the F and B maps;
    per row, the F views (F x key light) and the maps, and under them (with an environment) the
    lit views. Row and column labels (aobake.preview.grid) are never cut. Per-vertex rows have no
    maps. One exposure for every lit view."""
    size = rows[0][1][0].F.shape[0]
    lit_renders = [r for _, renders in rows for r in renders if r.lit is not None]
    scale = exposure_scale(lit_renders, exposure) if chain is not None and lit_renders else 1.0
    any_maps = any(row.inputs.maps is not None for row, _ in rows)
    columns = [f"az {az:g}, el {el:g}" for az, el in views]
    columns += map_labels(any(row.tangent is not None for row, _ in rows)) if any_maps else []
    cells, labels = [], []
    for row, renders in rows:
        f_panels, lit_panels = view_panels(renders, chain, views, scale)
        maps = map_panels(row.inputs.maps, size, row.tangent) if row.inputs.maps is not None else []
        cells.append(f_panels + maps)
        labels.append(_joined(row.label, "F x key light"))
        if lit_panels:
            cells.append(lit_panels)
            labels.append(_joined(row.label, LIT, f"env: {env_name}"))
    return grid(cells, labels, columns)


def strip(rows: list, chain: EnvChain | None, env_name: str | None, view, exposure: float = 0.0) -> np.ndarray:
    """(h, w, 3) strip of frames `rows` [(Row, renders of the one view)]: a column per frame,
    labelled by the row's label; the F x key light views, and under them the lit ones."""
    lit_renders = [r for _, renders in rows for r in renders if r.lit is not None]
    scale = exposure_scale(lit_renders, exposure) if chain is not None and lit_renders else 1.0
    shaded, lit = [], []
    for _, renders in rows:
        f_panels, lit_panels = view_panels(renders, chain, (view,), scale)
        shaded += f_panels
        lit += lit_panels
    where = f"az {view[0]:g}, el {view[1]:g}"
    cells, labels = [shaded], [_joined("F x key light", where)]
    if lit:
        cells.append(lit)
        labels.append(_joined(LIT, f"env: {env_name}", where))
    return grid(cells, labels, [row.label for row, _ in rows])


def render_rows(rows: list, chain: EnvChain | None, size: int, progress=NULL_PROGRESS,
                views=VIEWS) -> tuple[list, str]:
    """[(Row, renders)] and the renderer's name; per-vertex rows are not lit (no lat-long map)."""
    out, backend = [], ""
    progress.start("preview", len(rows), "rows")
    for row in rows:
        renders, backend = render(row.inputs, chain if row.inputs.latlong is not None else None, size, views)
        out.append((row, renders))
        progress.advance(1)
    progress.finish()
    return out, backend


def write_image(path: str, rows: list, env_path: str | None = None, size: int = PANEL, exposure: float = 0.0,
                progress=NULL_PROGRESS, frames: bool = False) -> str:
    """Render `rows` (with the environment at env_path, if any) and write the sheet PNG (with
    `frames`, the strip of one view per row); returns the renderer's name."""
    if not path.lower().endswith(".png"):
        raise OutputError(f"{path}: the contact sheet is a PNG; name it .png")
    chain = prefilter(load_env(env_path), progress=progress) if env_path else None
    if chain is not None and all(row.inputs.latlong is None for row in rows):
        log.warning("preview: per-vertex bakes have no lat-long map; --env adds no lit views")
    views = VIEWS[:1] if frames else VIEWS
    rendered, backend = render_rows(rows, chain, size, progress, views)
    env_name = os.path.splitext(os.path.basename(env_path))[0] if env_path else None
    picture = strip(rendered, chain, env_name, views[0], exposure) if frames else \
        sheet(rendered, chain, env_name, exposure=exposure)
    write_png8(path, picture)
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
    backend = write_image(path, rows, env_path, size, exposure, progress, frames=kind == "frames")
    return {"path": path, "renderer": backend, "name": name, "kind": kind, "rows": len(rows)}
