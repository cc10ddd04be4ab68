"""OBJ files: NAME.obj (+ NAME.mtl) written with the atlas UVs, for re-bakes and OBJ viewers; and OBJ/MTL text
read in any byte encoding and cleaned of what trimesh misreads (tabs, relative indices)."""

from __future__ import annotations

import codecs
import io
import os
import re

import numpy as np

from .atomic import write_text


def write_obj(path: str, positions: np.ndarray, normals: np.ndarray, uv: np.ndarray,
              faces: np.ndarray, texture: str | None = None, final: str | None = None,
              mtl_path: str | None = None, layout=None) -> None:
    """OBJ with v/vt/vn; uv in the OBJ convention (v = 0 is the image's bottom row).

    With `texture` (an sRGB-encoded picture: viewers decode map_Kd as colour), a sibling .mtl
    maps it as the diffuse colour so viewers show the bake.
    final, mtl_path : when `path` is a temporary name (a bake folder's transaction), the OBJ's
    final path (which names the .mtl) and where to write the .mtl meanwhile.
    layout : an objasset.ObjLayout (the input's groups and materials: face order, statements,
    the .mtl's text), which replaces `texture`'s one-material .mtl.
    """
    out = io.StringIO()
    out.write("# written by aobake\n")
    mtl = os.path.splitext(final or path)[0] + ".mtl"
    if layout is not None:
        write_text(mtl_path or mtl, layout.mtl)
        out.write(f"mtllib {os.path.basename(mtl)}\n")
    elif texture:
        write_text(mtl_path or mtl, f"# written by aobake\nnewmtl aobake\nKd 1 1 1\nKa 1 1 1\nmap_Kd {texture}\n")
        out.write(f"mtllib {os.path.basename(mtl)}\nusemtl aobake\n")
    # 17 digits: float64 read back bit for bit, so that `aobake bake NAME.obj --uv keep` lands on the
    # same texels (and a mesh far from its origin keeps its shape: 9 digits of 1e9 + x lose x)
    out.write(_rows("v %.17g %.17g %.17g\n", positions))
    out.write(_rows("vt %.17g %.17g\n", uv))
    out.write(_rows("vn %.6g %.6g %.6g\n", normals))
    corners = np.repeat(faces + 1, 3, axis=1)
    if layout is None:
        out.write(_rows("f %d/%d/%d %d/%d/%d %d/%d/%d\n", corners))
    else:
        corners = corners[layout.order]
        cuts = [0] + [pos for pos, _ in layout.statements] + [len(corners)]
        lines = [""] + [text + "\n" for _, text in layout.statements]
        for k, text in enumerate(lines):
            out.write(text)
            out.write(_rows("f %d/%d/%d %d/%d/%d %d/%d/%d\n", corners[cuts[k]:cuts[k + 1]]))
    write_text(path, out.getvalue())


def _rows(fmt: str, values: np.ndarray) -> str:
    """One formatted line per row: a single %-format of the whole array (np.savetxt loops in Python)."""
    return (fmt * len(values)) % tuple(values.ravel().tolist())


def read_text(path: str) -> str:
    with open(path, "rb") as f:
        return decode_text(f.read())


def decode_text(data: bytes) -> str:
    """Text of an OBJ or MTL file in whatever byte encoding it was written.

    trimesh decodes non-UTF-8 text through charset_normalizer, which is not installed: one
    Latin-1 byte in a comment failed the whole file ("No module named 'charset_normalizer'").
    OBJ and MTL keywords and numbers are ASCII, so any decoding that keeps ASCII keeps the
    geometry: a byte-order mark decides (UTF-8, UTF-16, UTF-32), else UTF-8 when it decodes,
    else UTF-16 when every other byte is zero, else Latin-1 (names may read wrongly; numbers
    cannot).
    """
    boms = ((codecs.BOM_UTF8, "utf-8-sig"), (codecs.BOM_UTF32_LE, "utf-32"), (codecs.BOM_UTF32_BE, "utf-32"),
            (codecs.BOM_UTF16_LE, "utf-16"), (codecs.BOM_UTF16_BE, "utf-16"))  # UTF-32 LE before UTF-16 LE
    for bom, codec in boms:
        if data.startswith(bom):
            return data.decode(codec, errors="replace")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        pass
    half = len(data) // 2
    if half and data[1::2].count(0) >= 0.9 * half:
        return data.decode("utf-16-le", errors="replace")
    if half and data[0::2].count(0) >= 0.9 * half:
        return data.decode("utf-16-be", errors="replace")
    return data.decode("latin-1")  # every byte is a character: never fails


def utf8_resolver(path: str):
    """trimesh's file resolver, with MTL files handed over as UTF-8 (see decode_text)."""
    import trimesh

    class Utf8Resolver(trimesh.resolvers.FilePathResolver):
        def get(self, name):
            data = super().get(name)
            return decode_text(data).encode("utf-8") if str(name).lower().endswith(".mtl") else data

    return Utf8Resolver(path)


def obj_needs_cleaning(text: str) -> bool:
    return "\t" in text or re.search(r"^\s*f\s[^\n]*(?:\s|/)-\d", text, flags=re.MULTILINE) is not None


def clean_obj_text(text: str) -> str:
    """OBJ text with tab separators turned into spaces and relative (negative) indices resolved.

    trimesh 5 skips `v<TAB>x y z` lines, so CornellBox-Original.obj, which mixes tabs and
    spaces and indexes faces relatively, loaded as eight copies of one small quad. Whitespace is
    normalized and negative v/vt/vn indices are made absolute, counting v, vt and vn lines as
    they come, as the OBJ format defines them.
    """
    counts = {"v": 0, "vt": 0, "vn": 0}
    out = []
    for line in text.splitlines():
        line = " ".join(line.split()) if "\t" in line else line
        head = line.split(None, 1)[0] if line.strip() else ""
        if head in counts:
            counts[head] += 1
        elif head == "f":
            corners = []
            for corner in line.split()[1:]:
                parts = corner.split("/")
                for k, kind in enumerate(("v", "vt", "vn")[: len(parts)]):
                    if parts[k].startswith("-"):
                        parts[k] = str(counts[kind] + 1 + int(parts[k]))
                corners.append("/".join(parts))
            line = "f " + " ".join(corners)
        out.append(line)
    return "\n".join(out) + "\n"
