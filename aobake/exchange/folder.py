"""The one writer of an output folder: every file staged, checked and checksummed, the manifest
last, all renamed into place together (exchange.atomic) or none.

    with output_folder(outdir) as out:
        write_png16(out.path("NAME_F.png"), F)          # staged under its final name
        out.write_manifest("NAME_manifest.json", manifest)  # + 'checksums' of the others; moved last
    files = out.final(files)                            # staged paths -> paths in outdir

Outputs that are single files at paths of their own (`aobake shade`, `compare`, `interpolate`)
use the file variant, `output_files()`: each file written under a temporary name beside its
final one, all renamed when the block ends. A failure or an interrupt inside either block leaves
the previous complete set, or nothing (not even the folder, when the block made it).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

from ..errors import OutputError
from .atomic import Transaction, transaction
from .manifest import write_manifest


def prepare_outdir(outdir: str) -> None:
    """Check that `outdir` is, or can be made, a writable folder, without making it (a failed
    run leaves no empty folder): the nearest existing ancestor must be a writable folder."""
    path = os.path.abspath(os.fspath(outdir))
    if "\x00" in path:
        raise OutputError(f"{outdir!r}: holds a NUL character")
    head = path
    while not os.path.exists(head):
        parent = os.path.dirname(head)
        if parent == head:
            break
        head = parent
    if not os.path.isdir(head):
        raise OutputError(f"{outdir}: cannot create output folder ({head} is not a folder)")
    if not os.access(head, os.W_OK | os.X_OK):
        raise OutputError(f"{outdir}: output folder is not writable" if head == path else
                          f"{outdir}: cannot create output folder ({head} is not writable)")


class OutputFolder:
    """An output folder being written: files go into `stage` (a hidden folder inside `outdir`)
    under their final names; the block's end moves them up into `outdir`, the manifest last."""

    def __init__(self, outdir: str, stage: str, tx: Transaction):
        self.outdir = outdir
        self.stage = stage
        self._tx = tx

    def path(self, name: str) -> str:
        """Where to write the file `name` (a base name) of the folder."""
        return os.path.join(self.stage, name)

    def checksums(self) -> dict:
        """{file name: {'size', 'sha256'}} of the files written so far, the manifest aside."""
        return {os.path.basename(f): record for f, record in self._tx.records().items()}

    def write_manifest(self, name: str, manifest: dict, checksums: bool = True) -> str:
        """Write `manifest` as the file `name`, moved into place after every other file; with
        `checksums` it first gets 'checksums' (checksums()) as its last key. Returns its staged path."""
        if checksums:
            manifest["checksums"] = self.checksums()
        path = self.path(name)
        self._tx.last(path)
        write_manifest(path, manifest)
        return path

    def final(self, files: dict) -> dict:
        """{key: path in outdir} of {key: staged path} (the names are kept)."""
        return {k: os.path.join(self.outdir, os.path.basename(v)) for k, v in files.items()}


@contextlib.contextmanager
def output_folder(outdir: str) -> Iterator[OutputFolder]:
    """An OutputFolder for `outdir` (checked by prepare_outdir, made when missing): committed
    when the block ends normally, removed on any exception or interrupt."""
    prepare_outdir(outdir)
    with transaction() as tx:
        yield OutputFolder(outdir, tx.staging(outdir), tx)


class OutputFiles:
    """Files at paths of their own written together: `path(final)` is the temporary name to write."""

    def __init__(self, tx: Transaction):
        self._tx = tx

    def path(self, final: str, last: bool = False) -> str:
        """The temporary name (beside `final`, same extension) under which to write `final`;
        `last`: renamed after every other file (a manifest naming them)."""
        return self._tx.path(final, last=last)

    def folder(self, path: str) -> str:
        """Make folder `path` when missing (removed again if the block fails); returns it."""
        return self._tx.folder(path)


@contextlib.contextmanager
def output_files() -> Iterator[OutputFiles]:
    """OutputFiles renamed into place when the block ends normally, all or none."""
    with transaction() as tx:
        yield OutputFiles(tx)
