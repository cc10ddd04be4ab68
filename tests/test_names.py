"""Every dotted ``aobake.…`` name written in the package's text and in the docs names something real.

Docstrings, comments, the README and the docs site name modules and functions; when code moves,
these names go stale silently. This test resolves each one: the longest importable module prefix,
then attributes from there.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOTTED = re.compile(r"(?<![\w./-])aobake(?:\.[A-Za-z_]\w*)+")
NOT_NAMES = {"aobake.toml", "aobake.lock", "aobake.log"}  # file names, not Python names


def texts() -> list[Path]:
    """The package's sources, the README and the docs pages."""
    return sorted([*ROOT.joinpath("aobake").rglob("*.py"), ROOT / "README.md", *ROOT.joinpath("docs").rglob("*.md")])


def resolves(dotted: str) -> bool:
    """Whether ``dotted`` names a module, or an attribute reached from the longest module prefix."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for attr in parts[cut:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def dotted_names() -> list[tuple[str, str]]:
    """(file:line, name) for every dotted aobake name in the texts."""
    found = []
    for path in texts():
        if not path.exists():
            continue
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for match in DOTTED.finditer(line):
                name = match.group(0).rstrip(".")
                if name not in NOT_NAMES:
                    found.append((f"{path.relative_to(ROOT)}:{number}", name))
    return found


def test_the_texts_name_aobake_objects():
    assert len(dotted_names()) > 20  # the scan finds the names the docs are full of


def test_every_dotted_name_resolves():
    stale = [f"{where}: {name}" for where, name in dotted_names() if not resolves(name)]
    assert not stale, "stale names:\n" + "\n".join(stale)
