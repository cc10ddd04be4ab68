"""The one refusal of outputs that would change the user's files, checked by every command
before any work: an output resolving (links followed, hard links by inode) to one of the run's
inputs, or landing in a folder that holds another bake's manifest (which this module reads to
tell: the only file it opens).
"""

from __future__ import annotations

import json
import os
import stat
from collections.abc import Iterable
from dataclasses import dataclass

from ..errors import OutputError

# the files of a bake folder that say whose it is (a bake's, a bake-anim's)
MANIFEST_ENDS = ("_manifest.json", "_keyframes.json")
MESH_OUTPUTS = (".obj", ".mtl", ".glb", ".ply")  # NAME.* of a bake folder
MAX_MANIFEST_BYTES = 64 << 20  # larger: not read (a hostile file must not stall the check)


@dataclass(frozen=True)
class Claim:
    """The files a run writes into `folder` by name: every file whose name starts with one of
    `prefixes` (a bake NAME: 'NAME_') or is one of `exact` (NAME.obj); `own` are the manifests
    among them (the run replaces its own earlier set, never another bake's)."""

    folder: str
    prefixes: tuple[str, ...]
    own: tuple[str, ...] = ()
    exact: tuple[str, ...] = ()

    @staticmethod
    def bake(folder, name: str, manifest: str = "_manifest.json") -> Claim:
        """A bake folder's NAME_* files and NAME.obj/.mtl/.glb/.ply; it owns its NAME_manifest.json
        (`manifest`: '_keyframes.json' for a bake-anim's), not another kind's of the same NAME."""
        return Claim(os.fspath(folder), (f"{name}_",), (name + manifest,), tuple(name + ext for ext in MESH_OUTPUTS))

    def covers(self, base: str) -> bool:
        return base.startswith(self.prefixes) or base in self.exact

    def describe(self) -> str:
        return " / ".join([*(p + "*" for p in self.prefixes), *self.exact])


def _real(path) -> str:
    return os.path.realpath(os.path.abspath(os.fspath(path)))


def _identity(path, follow: bool = True):
    try:
        st = os.stat(path) if follow else os.lstat(path)
    except (OSError, ValueError):
        return None
    return st.st_dev, st.st_ino


def _places(path) -> set[str]:
    """Where writing could change the file `path` names: the path itself (its folder's links
    followed: replacing a link replaces the user's link) and its target (all links followed)."""
    path = os.fspath(path)
    return {os.path.join(_real(os.path.dirname(os.path.abspath(path))), os.path.basename(path)), _real(path)}


def is_bake_manifest(path: str) -> bool:
    """Whether `path` is a regular file holding an aobake manifest (a JSON object with 'aobake'
    versions or 'checksums'); read only when small."""
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode) or st.st_size > MAX_MANIFEST_BYTES:
            return False
        with open(path, "rb") as f:
            data = json.loads(f.read())
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(data, dict) and ("aobake" in data or "checksums" in data or "aobake_version" in data)


def foreign_manifest(folder: str, own: Iterable[str] = ()) -> str | None:
    """The path of an aobake manifest in `folder` that is not one of `own` (file names), or None."""
    own = set(own)
    try:
        names = sorted(os.listdir(folder))
    except OSError:
        return None  # not there yet (or unreadable: the write reports that)
    for base in names:
        if base.endswith(MANIFEST_ENDS) and base not in own and is_bake_manifest(os.path.join(folder, base)):
            return os.path.join(folder, base)
    return None


def check_outputs(inputs: Iterable = (), files: Iterable = (), claims: Iterable[Claim] = (),
                  error=OutputError, others: bool = True) -> None:
    """Refuse, before any work, outputs that would change the user's files: `error` (one line)
    when an output file in `files` or a file a `claims` entry covers resolves (links followed)
    to one of `inputs` (every file the run reads: meshes, their MTL/.bin/textures, occluders,
    sources, cages, env maps, configs, the pack-into texture), or when an output lands in a
    folder holding another bake's manifest (one that no claim of this run owns; not checked
    without `others`: a library writer of one bake among several of a command's)."""
    places: dict[str, str] = {}
    ids: dict[tuple, str] = {}
    for path in inputs:
        if path is None:
            continue
        path = os.fspath(path)
        for place in _places(path):
            places.setdefault(place, path)
        for follow in (True, False):
            key = _identity(path, follow)
            if key is not None:
                ids.setdefault(key, path)
    claims = list(claims)
    owned: dict[str, set[str]] = {}
    for claim in claims:
        owned.setdefault(_real(claim.folder), set()).update(claim.own)
    for out in map(os.fspath, files):
        hit = next((places[p] for p in _places(out) if p in places), None)
        if hit is None:
            key = _identity(out)
            hit = ids.get(key) if key is not None else None
        if hit is not None:
            raise error(f"{out}: would replace the input {hit}; give another output path")
        if others:
            _refuse_foreign(out, _real(os.path.dirname(os.path.abspath(out))), owned, error)
    for claim in claims:
        folder = _real(claim.folder)
        for place, path in places.items():
            if os.path.dirname(place) == folder and claim.covers(os.path.basename(place)):
                raise error(f"{path}: the output files {claim.describe()} in {claim.folder} would replace this "
                            "input; give another output folder (-o) or --name")
        if others:
            _refuse_foreign(claim.folder, folder, owned, error)


def _refuse_foreign(out: str, folder: str, owned: dict[str, set[str]], error) -> None:
    other = foreign_manifest(folder, owned.get(folder, ()))
    if other is not None:
        raise error(f"{out}: {folder} is the bake folder of {os.path.basename(other)}; "
                    "write into another folder (the files of a bake are only its own)")
