"""exchange.folder: the one writer of an output folder, and its file variant."""

from __future__ import annotations

import hashlib
import json
import os

import pytest

from aobake.errors import OutputError
from aobake.exchange.atomic import write_bytes
from aobake.exchange.folder import output_files, output_folder, prepare_outdir


def test_folder_commits_every_file_and_a_manifest_of_their_checksums(tmp_path):
    outdir = tmp_path / "new" / "out"
    with output_folder(str(outdir)) as out:
        write_bytes(out.path("a.bin"), b"alpha")
        write_bytes(out.path("b.bin"), b"beta" * 1000)
        assert not outdir.joinpath("a.bin").exists()  # staged, not yet in place
        manifest = out.write_manifest("x_manifest.json", {"name": "x"})
    files = out.final({"a": out.path("a.bin"), "manifest": out.path("x_manifest.json")})
    assert files == {"a": str(outdir / "a.bin"), "manifest": str(outdir / "x_manifest.json")}
    assert sorted(os.listdir(outdir)) == ["a.bin", "b.bin", "x_manifest.json"]  # no staging folder left
    written = json.loads((outdir / "x_manifest.json").read_text())
    assert list(written) == ["name", "checksums"]
    for name, data in (("a.bin", b"alpha"), ("b.bin", b"beta" * 1000)):
        assert written["checksums"][name] == {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    assert os.path.basename(manifest) == "x_manifest.json"


def test_folder_without_checksums_writes_the_manifest_as_given(tmp_path):
    with output_folder(str(tmp_path)) as out:
        write_bytes(out.path("a.bin"), b"alpha")
        out.write_manifest("m.json", {"k": 1}, checksums=False)
    assert json.loads((tmp_path / "m.json").read_text()) == {"k": 1}


def test_a_failure_leaves_the_previous_set_or_nothing(tmp_path):
    outdir = tmp_path / "made"
    with pytest.raises(RuntimeError), output_folder(str(outdir)) as out:
        write_bytes(out.path("a.bin"), b"alpha")
        raise RuntimeError("cut")
    assert not outdir.exists()  # the folder it made is gone again
    with output_folder(str(outdir)) as out:
        write_bytes(out.path("a.bin"), b"first")
    with pytest.raises(RuntimeError), output_folder(str(outdir)) as out:
        write_bytes(out.path("a.bin"), b"second")
        raise RuntimeError("cut")
    assert os.listdir(outdir) == ["a.bin"] and (outdir / "a.bin").read_bytes() == b"first"


def test_files_at_their_own_paths_are_all_or_none(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "sub" / "b.png"
    with pytest.raises(RuntimeError), output_files() as out:
        out.folder(str(b.parent))
        write_bytes(out.path(str(a)), b"{}")
        raise RuntimeError("cut")
    assert os.listdir(tmp_path) == []
    with output_files() as out:
        out.folder(str(b.parent))
        write_bytes(out.path(str(a)), b"{}")
        write_bytes(out.path(str(b)), b"png")
    assert a.read_bytes() == b"{}" and b.read_bytes() == b"png"


def test_an_unusable_folder_is_refused_before_anything_is_made(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputError, match="is not a folder"):
        prepare_outdir(str(blocker / "out"))
    with pytest.raises(OutputError, match="NUL"):
        prepare_outdir("bad\x00name")
