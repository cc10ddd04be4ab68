"""Fixtures shared by every test: the GL context, the output folder, the atlas cache, and the
glTF validation of every GLB written. Helpers and scene builders are in tests/helpers."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from aobake.errors import BackendUnavailable
from aobake.gl.context import get_context
from tests.helpers.scenes import gltf_validator_available, validate_glbs


@pytest.fixture(scope="session")
def gl_ctx():
    """The shared GL context (gl/context.py); a test that needs it skips, with the reason, when
    EGL cannot start (`make install` names the Debian packages)."""
    try:
        return get_context()
    except BackendUnavailable as exc:
        pytest.skip(f"no GL context: {exc}")


@pytest.fixture
def tmp_out(tmp_path):
    out = tmp_path / "out"
    return str(out)


@pytest.fixture(autouse=True)
def _test_cache(monkeypatch, tmp_path_factory):
    """Atlas cache in a per-session temporary folder, never the user's ~/.cache."""
    monkeypatch.setenv("AOBAKE_CACHE", str(tmp_path_factory.getbasetemp() / "aobake-cache"))


def written_by_aobake(path: Path) -> bool:
    """Whether a GLB's asset.generator is aobake (test inputs built by gltf_builder.py are not)."""
    with open(path, "rb") as f:
        head = f.read(20)
        if len(head) < 20 or head[:4] != b"glTF":
            return False
        length = int.from_bytes(head[12:16], "little")
        try:
            return json.loads(f.read(length)).get("asset", {}).get("generator") == "aobake"
        except ValueError:
            return False


@pytest.fixture(scope="session", autouse=True)
def _every_glb_validated(tmp_path_factory):
    """After the session, the Khronos glTF-Validator checks every GLB aobake wrote in the tests (as
    trimesh's tests do); skipped where node or the validator is missing (`make install` installs it)."""
    yield
    if not gltf_validator_available():
        return
    glbs = [p for p in sorted(Path(tmp_path_factory.getbasetemp()).rglob("*.glb")) if written_by_aobake(p)]
    bad = [r for r in validate_glbs(glbs) if r["errors"]] if glbs else []
    assert not bad, f"glTF-Validator errors in {len(bad)} of {len(glbs)} GLBs: {bad[:3]}"
