"""The house rule of DESIGN.md: files are read and written only in aobake/exchange/.

Every call that opens or loads a file is found in the syntax tree of each module outside
exchange/; the few allowed ones are listed with their reason. A folder listing or an in-memory
image buffer is not a file read."""

import ast
from pathlib import Path

AOBAKE = Path(__file__).resolve().parents[2] / "aobake"

# calls that read or write a file's bytes, by the called name
FILE_CALLS = {"open", "fdopen", "load", "loadtxt", "fromfile", "save", "savez", "tofile", "read_text",
              "read_bytes", "write_text", "write_bytes", "load_mesh", "load_path", "load_scene"}

ALLOWED = {
    ("cache.py", "np.load"): "the atlas cache reads its own entries",
    ("cache.py", "open"): "the atlas cache writes its own entries (atomically)",
    ("cache.py", "np.savez"): "the atlas cache writes its own entries (atomically)",
    ("env/envfile.py", "oiio.ImageInput.open"): "environment maps and their mip chain: env's own file",
    ("env/envfile.py", "out.open"): "environment maps and their mip chain: env's own file",
    ("gl/bake.py", "(resources.files('aobake.gl') / 'shaders' / name).read_text"): "shaders: package data",
    ("unwrap/__init__.py", "cache.load"): "the atlas cache's own method, not a file call",
    ("denoise_design.py", "store.load"): "the atlas cache's own method (the denoiser's design), not a file call",
    ("rastercache.py", "cache.load"): "the atlas cache's own method (a layout's texel points), not a file call",
}


def file_calls(path: Path) -> list[tuple[int, str]]:
    """(line, called expression) of each call in `path` whose name is in FILE_CALLS, calls of
    functions imported from aobake.exchange aside (those are exchange's own)."""
    tree = ast.parse(path.read_text())
    from_exchange = {alias.asname or alias.name for node in ast.walk(tree)
                     if isinstance(node, ast.ImportFrom) and "exchange" in (node.module or "").split(".")
                     for alias in node.names}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None
            if name in FILE_CALLS and not (isinstance(f, ast.Name) and f.id in from_exchange):
                out.append((node.lineno, ast.unparse(f)))
    return out


def test_files_are_opened_only_in_exchange():
    found = []
    for path in sorted(AOBAKE.rglob("*.py")):
        rel = path.relative_to(AOBAKE).as_posix()
        if rel.startswith("exchange/"):
            continue
        found += [f"aobake/{rel}:{line}: {call}" for line, call in file_calls(path) if (rel, call) not in ALLOWED]
    assert not found, "file I/O outside aobake/exchange/ (move it there, or allow it):\n" + "\n".join(found)


def test_the_scan_sees_a_file_read():
    """The scan is not blind: exchange's density-volume reader loads a file."""
    assert file_calls(AOBAKE / "exchange" / "volume.py")
