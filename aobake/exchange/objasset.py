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

import logging
import os
import re
import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..paths import check_regular
from .obj import clean_obj_text, obj_needs_cleaning, read_text

log = logging.getLogger("aobake")

MAP_KEYWORDS = ("bump", "disp", "decal", "refl", "norm")  # and every map_*
# MTL map options and how many arguments each takes (-o, -s and -t take 1 to 3 numbers)
MAP_OPTIONS = {"-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1, "-imfchan": 1,
               "-mm": 2, "-o": 3, "-s": 3, "-t": 3, "-texres": 1, "-type": 1}
DEFAULT_MATERIAL = "aobake"
STATE_KEYWORDS = ("o", "g", "s", "usemtl")  # the statements a face carries, in the order written
STATEMENTS = re.compile(r"^[ \t]*(?:o|g|s|usemtl|mtllib)[ \t]", re.MULTILINE)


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
    data, size = ordered.tobytes(), 9 * 8
    return [data[i:i + size] for i in range(0, len(data), size)]


PARSED_KEPT = 4  # OBJ inputs whose parse is kept (read_obj_input): a bake reads its few inputs 2-3 times
_parsed: OrderedDict = OrderedDict()  # {(path, device, inode, size, mtime_ns, ctime_ns): ObjInput}, the newest last
_parsed_lock = threading.Lock()


def read_obj_input(path: str) -> ObjInput:
    """The groups and materials of the OBJ at `path` per triangle (see the module's note).

    One bake asks several times (the texture-set check for its `usemtl` materials, an unwrap's
    --texel-density for its `o`/`g` objects, NAME.obj's layout): the file is parsed once while
    its absolute path, device, inode, size and modification and change times stay the same, and
    the last PARSED_KEPT parses are kept (the ObjInput is shared: read it, never change it;
    forget_parses drops them)."""
    st = os.stat(path)
    key = (os.path.abspath(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
    with _parsed_lock:
        if key in _parsed:
            _parsed.move_to_end(key)
            return _parsed[key]
    parsed = parse_obj_input(path)
    with _parsed_lock:
        _parsed[key] = parsed
        while len(_parsed) > PARSED_KEPT:
            _parsed.popitem(last=False)
    return parsed


def forget_parses() -> None:
    """Drop the kept parses (a batch, between assets: a 2M-triangle OBJ's is several hundred MB)."""
    with _parsed_lock:
        _parsed.clear()


def parse_obj_input(path: str) -> ObjInput:
    """read_obj_input's parse of the file, every time."""
    text = read_text(path)
    if STATEMENTS.search(text) is None:  # no groups, no materials: nothing to keep, nothing to parse
        return ObjInput({}, [], np.zeros(0, dtype=np.int64), [])
    if obj_needs_cleaning(text):
        text = clean_obj_text(text)
    state = dict.fromkeys(STATE_KEYWORDS)
    states: dict = {(None,) * len(STATE_KEYWORDS): 0}
    current = 0
    v_rows, f_rows, f_state, mtllibs = [], [], [], []
    for line in text.replace("\\\n", " ").splitlines():
        if line.startswith("v "):  # the bulk of a file: parsed together below
            v_rows.append(line[2:])
            continue
        if line.startswith("f "):
            f_rows.append(line[2:])
            f_state.append(current)
            continue
        head, _, rest = line.strip().partition(" ")
        rest = rest.split("#", 1)[0].strip() if head != "usemtl" else rest.strip()
        if head == "v":
            v_rows.append(rest)
        elif head == "f":
            f_rows.append(rest)
            f_state.append(current)
        elif head in STATE_KEYWORDS:
            state[head] = rest or None
            current = states.setdefault(tuple(state[k] for k in STATE_KEYWORDS), len(states))
        elif head == "mtllib" and rest:
            mtllibs.append(os.path.join(os.path.dirname(path), rest.replace("\\", "/")))
    vertices = np.array([r.split("#", 1)[0].split()[:3] for r in v_rows], dtype=np.float64).reshape(-1, 3)
    tris, tri_face = fan(f_rows)
    tri_state = np.asarray(f_state, dtype=np.int64)[tri_face]
    v, t = vertices, tris
    ok = (t >= 0).all(axis=1) & (t < len(v)).all(axis=1)
    keys: dict = {}
    for i, key in zip(np.flatnonzero(ok), triangle_keys(v[t[ok]])):
        keys.setdefault(key, int(i))
    return ObjInput(keys, list(states), tri_state, mtllibs)


def face_materials(inputs, corners: np.ndarray) -> tuple[np.ndarray, list]:
    """(labels (F,) int64, names): the `usemtl` material of each of the bake's faces ((F, 3, 3)
    `corners`, their positions) in the OBJ inputs, as an index into `names` (the materials in
    order of first use; -1 for a face of no material, of another format or not found)."""
    return face_states(inputs, corners, lambda state: state[3])


def face_objects(inputs, corners: np.ndarray) -> tuple[np.ndarray, list]:
    """(labels (F,) int64, names): the object of each of the bake's faces in the OBJ inputs, as
    face_materials finds materials; an object is named by its `o` and `g` statements, each a
    tuple of the names it answers to (`o` first); -1 for a face under neither."""
    return face_states(inputs, corners, lambda state: tuple(n for n in state[:2] if n) or None)


def face_states(inputs, corners: np.ndarray, pick) -> tuple[np.ndarray, list]:
    """(labels (F,) int64, values): `pick(state)` (a value, or None for none) of the statements
    (STATE_KEYWORDS) each of the bake's faces was written under in the OBJ inputs, matched by
    position ((F, 3, 3) `corners`), as an index into `values` (in order of first use; -1 for a
    face whose pick is None, of another format or not found)."""
    labels = np.full(len(corners), -1, dtype=np.int64)
    values: list = []
    keys: list | None = None
    for path in inputs:
        if os.path.splitext(os.fspath(path))[1].lower() != ".obj":
            continue
        source = read_obj_input(os.fspath(path))
        if not source.keys:
            continue
        keys = triangle_keys(corners) if keys is None else keys
        tri = np.array([source.keys.get(key, -1) for key in keys], dtype=np.int64)
        picked = [pick(state) for state in source.states]
        for v in dict.fromkeys(x for x in picked if x is not None):
            if v not in values:
                values.append(v)
        index = np.array([-1 if v is None else values.index(v) for v in picked], dtype=np.int64)
        take = (tri >= 0) & (labels < 0)
        labels[take] = index[source.tri_state[tri[take]]]
    return labels, values


SLASHES = re.compile(r"/\S*")  # a corner's vt and vn indices


def fan(rows: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) int64 zero-based vertex triangles of OBJ `f` rows (without the `f`: corners
    v, v/vt, v//vn, v/vt/vn; positive indices) fanned as trimesh fans a polygon, and the row
    of each triangle (T,)."""
    rows = [SLASHES.sub("", r.split("#", 1)[0]) for r in rows]
    counts = np.array([len(r.split()) for r in rows], dtype=np.int64)
    corners = np.array(" ".join(rows).split(), dtype=np.int64) - 1
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    tris, rows_of = [], []
    for k in np.unique(counts[counts >= 3]).tolist():
        mine = np.flatnonzero(counts == k)
        j = np.arange(1, k - 1)
        s = starts[mine][:, None]
        tris.append(np.stack([np.broadcast_to(corners[s], (len(mine), k - 2)), corners[s + j], corners[s + j + 1]],
                             axis=-1).reshape(-1, 3))
        rows_of.append(np.repeat(mine, k - 2))
    if not tris:
        return np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
    order = np.argsort(np.concatenate(rows_of), kind="stable")  # the file's order
    return np.concatenate(tris)[order], np.concatenate(rows_of)[order]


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


def obj_layout(inputs, corners: np.ndarray, name: str, final_folder: str, preview: str | None, f_png: str,
               set_pngs: dict | None = None, face_set: tuple | None = None) -> ObjLayout:
    """How NAME.obj lays out the bake's faces: (F, 3, 3) `corners` (the faces' positions).

    inputs : the bake's input paths (OBJ ones give groups and materials);
    final_folder : the folder NAME.mtl ends in (map paths are relative to it);
    preview, f_png : file names of F sRGB-encoded (None: no diffuse map) and of F (linear) beside
        NAME.mtl; set_pngs : {material name: file name of its own F} (texture sets), else f_png;
    face_set : (labels (F,) int, names): the material of faces no input material holds (a glTF's
        texture sets: `usemtl SET`; label -1 or None: DEFAULT_MATERIAL).
    """
    n = len(corners)
    states: list = [(None, None, None, None)]  # index 0: no input statement (another format, unmatched)
    state_of = np.zeros(n, dtype=np.int64)
    if face_set is not None:
        labels, set_names = face_set
        states += [(None, None, None, m) for m in set_names]
        state_of = np.where(np.asarray(labels) >= 0, np.asarray(labels) + 1, 0).astype(np.int64)
    mtl_parts: list = []
    keys: list | None = None  # the bake's triangle keys, made when an input has statements to match
    for path in inputs:
        if os.path.splitext(os.fspath(path))[1].lower() != ".obj":
            continue
        try:
            source = read_obj_input(os.fspath(path))
        except (ValueError, IndexError, OSError) as exc:  # the mesh reader took it: keep the bake, say so
            log.warning("%s: its groups and materials are not kept in %s.obj (%s: %s)", path, name,
                        type(exc).__name__, exc)
            continue
        mtl_parts += [mtl for mtl in source.mtllibs if mtl not in mtl_parts]
        if not source.keys:
            continue
        keys = triangle_keys(corners) if keys is None else keys
        tri = np.array([source.keys.get(key, -1) for key in keys], dtype=np.int64)
        take = (tri >= 0) & (state_of == 0) if face_set is None else tri >= 0
        state_of[take] = len(states) + source.tri_state[tri[take]]
        states += source.states
    # the bake's face order, which is the reader's (trimesh groups an OBJ's faces by material):
    # NAME.obj read again gives the same faces in the same order, so a re-bake lands on the same texels
    order = np.arange(n)
    named = [dict(zip(STATE_KEYWORDS, s), usemtl=s[3] or DEFAULT_MATERIAL) for s in states]
    statements, current = [], dict.fromkeys(STATE_KEYWORDS)
    used: list = []
    runs = np.flatnonzero(np.diff(state_of[order], prepend=-1))  # where the state changes
    for pos in runs.tolist():
        state = named[state_of[order[pos]]]
        for k in STATE_KEYWORDS:
            if state[k] != current[k]:  # a bare `g` / `o` ends a group, `s off` smoothing
                statements.append((pos, f"{k} {state[k]}" if state[k] is not None else "s off" if k == "s" else k))
        current = state
        if state["usemtl"] not in used:
            used.append(state["usemtl"])
    pngs = dict(set_pngs or {})
    return ObjLayout(order, statements, mtl_text(mtl_parts, used, final_folder, preview,
                                                 lambda material: pngs.get(material, f_png)))


def mtl_text(mtl_paths, used, final_folder: str, preview: str | None, f_png) -> str:
    """NAME.mtl: each input MTL as it was (maps re-pointed, F added to each material: `f_png`
    (material name) -> the file name of its F), then the materials `used` that none defines (F
    alone; `aobake` with the preview as its diffuse map)."""
    out = ["# written by aobake: the input's materials, map paths relative to this folder, F as map_Ka"]
    defined: list = []
    for path in mtl_paths:
        try:
            text = read_text(check_regular(path))  # a FIFO named by mtllib would block the writer
        except (OSError, InputError):
            out.append(f"# {os.path.basename(path)}: cannot be read; its materials hold F alone")
            continue
        out.append(f"# from {os.path.basename(path)}")
        out += material_lines(text.splitlines(), os.path.dirname(path), final_folder, f_png, defined)
    for material in used:
        if material not in defined:
            out.append(f"newmtl {material}")
            if material == DEFAULT_MATERIAL and preview is not None:
                out += ["Kd 1 1 1", "Ka 1 1 1", f"map_Kd {preview}"]
            out.append(f"map_Ka {f_png(material)}")
    return "\n".join(out) + "\n"


def material_lines(lines, mtl_folder: str, final_folder: str, f_png, defined: list) -> list[str]:
    """The lines of one MTL, maps re-pointed, each material closed by its F's map (`f_png`
    (material name) -> file name; `defined` receives the material names)."""
    out: list = []
    has_ka, inside, end = False, False, 0

    def close():  # after the material's last statement, before the blank lines that part it from the next
        if inside:
            out.insert(end, f"{'map_ao' if has_ka else 'map_Ka'} {f_png(defined[-1])}")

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
