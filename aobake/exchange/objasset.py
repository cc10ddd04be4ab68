"""NAME.obj and NAME.mtl of OBJ inputs kept as the user's asset: their groups (`o`, `g`, `s`),
their materials (`usemtl`) and every statement of the MTL files they name, plus F.

The mesh reader (trimesh) forgets which `g` and `usemtl` each face had, so the input OBJ is
read again here, only for that: each triangle of the bake is found among the input's triangles
(polygons fanned as trimesh fans them) by its three positions, which both readers parse from the
same text into the same float64. The output's faces follow the bake's order (the reader's), with
the input's `o` / `g` / `s` / `usemtl` statements where they change.

The MTL: every input MTL file, every line of it as it was, except the paths of its maps
(`map_*`, `bump`, `disp`, `decal`, `refl`, `norm`), which are rewritten relative to the output
folder so they still name the input's files (nothing is copied; an absolute path stays absolute,
and where no relative path exists, on another Windows drive, the absolute path is written).
Each material gains `map_Ka NAME_F.png` (F, linear data), or, when it has its own `map_Ka`,
`map_ao NAME_F.png` (a name readers ignore, so the user's map keeps its place). Faces of no
input material (no `usemtl`, another file format) take the material `aobake`: F sRGB-encoded
as its diffuse map, so viewers show the bake, as before.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .obj import clean_obj_text, obj_needs_cleaning, read_text

MAP_KEYWORDS = ("bump", "disp", "decal", "refl", "norm")  # and every map_*
# MTL map options and how many arguments each takes (-o, -s and -t take 1 to 3 numbers)
MAP_OPTIONS = {"-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1, "-imfchan": 1,
               "-mm": 2, "-o": 3, "-s": 3, "-t": 3, "-texres": 1, "-type": 1}
DEFAULT_MATERIAL = "aobake"
STATE_KEYWORDS = ("o", "g", "s", "usemtl")  # the statements a face carries, in the order written


@dataclass(frozen=True)
class ObjInput:
    """What an OBJ input says about its faces, beside their geometry.

    keys : {bytes: triangle index}   each triangle's three positions, sorted (`triangle_keys`)
    states : list of tuples          (o, g, s, usemtl) lines (or None) in force at a triangle
    tri_state : (T,) int64           each triangle's index into states
    mtllibs : list of str            the MTL files it names, as paths
    """

    keys: dict
    states: list
    tri_state: np.ndarray
    mtllibs: list


def triangle_keys(corners: np.ndarray) -> list[bytes]:
    """Keys of (T, 3, 3) float64 triangle positions, equal for the same three points in any
    order or winding (-0.0 and 0.0 alike)."""
    corners = np.asarray(corners, dtype=np.float64) + 0.0
    order = np.lexsort((corners[..., 2], corners[..., 1], corners[..., 0]), axis=-1)
    ordered = np.ascontiguousarray(np.take_along_axis(corners, order[..., None], axis=1))
    return [row.tobytes() for row in ordered.reshape(len(ordered), 9)]


def read_obj_input(path: str) -> ObjInput:
    """The groups and materials of the OBJ at `path` per triangle (see the module's note)."""
    text = read_text(path)
    if obj_needs_cleaning(text):
        text = clean_obj_text(text)
    vertices: list = []
    state = dict.fromkeys(STATE_KEYWORDS)
    states: dict = {}
    tris, tri_state, mtllibs = [], [], []
    for line in text.replace("\\\n", " ").splitlines():
        head, _, rest = line.strip().partition(" ")
        rest = rest.split("#", 1)[0].strip() if head != "usemtl" else rest.strip()
        if head == "v":
            vertices.append([float(x) for x in rest.split()[:3]])
        elif head == "f":
            corners = [int(c.split("/")[0]) for c in rest.split()]
            corners = [c - 1 if c > 0 else len(vertices) + c for c in corners]
            index = states.setdefault(tuple(state[k] for k in STATE_KEYWORDS), len(states))
            for k in range(1, len(corners) - 1):  # a fan, as trimesh triangulates
                tris.append((corners[0], corners[k], corners[k + 1]))
                tri_state.append(index)
        elif head in STATE_KEYWORDS:
            state[head] = rest or None
        elif head == "mtllib" and rest:
            mtllibs.append(os.path.join(os.path.dirname(path), rest.replace("\\", "/")))
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    ok = (t >= 0).all(axis=1) & (t < len(v)).all(axis=1)
    keys: dict = {}
    for i, key in zip(np.flatnonzero(ok), triangle_keys(v[t[ok]])):
        keys.setdefault(key, int(i))
    return ObjInput(keys, list(states), np.asarray(tri_state, dtype=np.int64), mtllibs)


@dataclass(frozen=True)
class ObjLayout:
    """The output OBJ's face order and statements, and its MTL.

    order : (F,) int64              the mesh faces in the order written
    statements : list of (int, str) lines written before the face at that position of `order`
    mtl : str                       NAME.mtl's text
    """

    order: np.ndarray
    statements: list
    mtl: str


def obj_layout(inputs, corners: np.ndarray, name: str, final_folder: str, preview: str, f_png: str) -> ObjLayout:
    """How NAME.obj lays out the bake's faces: (F, 3, 3) `corners` (the faces' positions).

    inputs : the bake's input paths (OBJ ones give groups and materials);
    final_folder : the folder NAME.mtl ends in (map paths are relative to it);
    preview, f_png : file names of F sRGB-encoded and of F (linear) beside NAME.mtl.
    """
    n = len(corners)
    state_of = [None] * n
    mtl_parts: list = []
    keys = triangle_keys(corners) if n else []
    for path in inputs:
        if os.path.splitext(os.fspath(path))[1].lower() != ".obj":
            continue
        source = read_obj_input(os.fspath(path))
        for f, key in enumerate(keys):
            tri = source.keys.get(key)
            if tri is not None and state_of[f] is None:
                state_of[f] = source.states[source.tri_state[tri]]
        mtl_parts += [mtl for mtl in source.mtllibs if mtl not in mtl_parts]
    # the bake's face order, which is the reader's (trimesh groups an OBJ's faces by material):
    # NAME.obj read again gives the same faces in the same order, so a re-bake lands on the same texels
    order = np.arange(n)
    statements, current = [], dict.fromkeys(STATE_KEYWORDS)
    used: list = []
    for pos, f in enumerate(order.tolist()):
        state = dict(zip(STATE_KEYWORDS, state_of[f] or (None, None, None, None)))
        state["usemtl"] = state["usemtl"] or DEFAULT_MATERIAL
        for k in STATE_KEYWORDS:
            if state[k] != current[k] and (state[k] is not None or k == "s"):
                statements.append((pos, f"{k} {state[k] if state[k] is not None else 'off'}"))
        current = state
        if state["usemtl"] not in used:
            used.append(state["usemtl"])
    return ObjLayout(order, statements, mtl_text(mtl_parts, used, final_folder, preview, f_png))


def mtl_text(mtl_paths, used, final_folder: str, preview: str, f_png: str) -> str:
    """NAME.mtl: each input MTL as it was (maps re-pointed, F added to each material), then the
    materials `used` that none defines (F alone; `aobake` with the preview as its diffuse map)."""
    out = ["# written by aobake: the input's materials, map paths relative to this folder, F as map_Ka"]
    defined: list = []
    for path in mtl_paths:
        try:
            text = read_text(path)
        except OSError:
            out.append(f"# {os.path.basename(path)}: cannot be read; its materials hold F alone")
            continue
        out.append(f"# from {os.path.basename(path)}")
        out += material_lines(text.splitlines(), os.path.dirname(path), final_folder, f_png, defined)
    for material in used:
        if material not in defined:
            out.append(f"newmtl {material}")
            if material == DEFAULT_MATERIAL:
                out += ["Kd 1 1 1", "Ka 1 1 1", f"map_Kd {preview}"]
            out.append(f"map_Ka {f_png}")
    return "\n".join(out) + "\n"


def material_lines(lines, mtl_folder: str, final_folder: str, f_png: str, defined: list) -> list[str]:
    """The lines of one MTL, maps re-pointed, each material closed by F's map (`defined`
    receives the material names)."""
    out: list = []
    has_ka, inside, end = False, False, 0

    def close():  # after the material's last statement, before the blank lines that part it from the next
        if inside:
            out.insert(end, f"{'map_ao' if has_ka else 'map_Ka'} {f_png}")

    for line in lines:
        head = line.strip().split(None, 1)[0] if line.strip() else ""
        if head == "newmtl":
            close()
            defined.append(line.strip()[7:].strip())
            has_ka, inside = False, True
        elif head.lower().startswith("map_") or head.lower() in MAP_KEYWORDS:
            has_ka = has_ka or head.lower() == "map_ka"
            line = repoint(line, mtl_folder, final_folder)
        out.append(line)
        if head and not head.startswith("#"):
            end = len(out)
    close()
    return out


def repoint(line: str, mtl_folder: str, final_folder: str) -> str:
    """A map statement with its file named relative to `final_folder` (options kept)."""
    tokens = line.split("#", 1)[0].split()
    head, args = tokens[0], tokens[1:]
    i = 0
    while i < len(args) and args[i].lower() in MAP_OPTIONS:
        take = MAP_OPTIONS[args[i].lower()]
        i += 1
        for _ in range(take):
            if i < len(args) and (take != 3 or _is_number(args[i])):
                i += 1
    name = " ".join(args[i:])
    if not name:
        return line
    path = name.replace("\\", "/")
    if not os.path.isabs(path):
        path = os.path.join(mtl_folder, path)
        if not os.path.exists(path) and os.path.exists(os.path.join(mtl_folder, os.path.basename(path))):
            path = os.path.join(mtl_folder, os.path.basename(path))  # as trimesh finds a map
        try:
            path = os.path.relpath(os.path.abspath(path), os.path.abspath(final_folder)).replace(os.sep, "/")
        except ValueError:  # another drive: no relative path exists
            path = os.path.abspath(path)
    return " ".join([head, *args[:i], path])


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
