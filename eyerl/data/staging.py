"""A staging folder for atomic dataset output: built beside the target, renamed onto it.

    with StagingDir(out, overwrite=False) as tmp:
        ...write everything under tmp...
    # out now holds it; nothing exists at out (and no tmp is left) if the block raised

The folder is made with the process's umask (``tempfile.mkdtemp`` would make it 0700), so the
dataset gets the permissions any other output of the user's would.
"""

from __future__ import annotations

import os
import secrets
import shutil
from pathlib import Path
from types import TracebackType

from eyerl.data.video import DatasetError


def fresh_dir(parent: Path, prefix: str) -> Path:
    """A new empty folder ``parent/prefix<random>``, made with the umask's permissions."""
    for _ in range(100):
        path = parent / f"{prefix}{secrets.token_hex(4)}"
        try:
            path.mkdir()  # mode 0o777 & ~umask
        except FileExistsError:
            continue
        return path
    raise OSError(f"{parent}: cannot create a staging folder")


def replace_dir(src: Path, out: Path) -> None:
    """Move ``src`` onto ``out``, replacing a previous ``out`` only once ``src`` is in place."""
    old = None
    if out.exists():
        old = fresh_dir(out.parent, f".{out.name}.old-")
        os.replace(out, old / "data")
    try:
        os.replace(src, out)
    except OSError:
        if old is not None:  # put the previous one back
            os.replace(old / "data", out)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


class StagingDir:
    """Context manager yielding a hidden folder beside ``out``, committed on success.

    Args:
        out: the folder to create.
        overwrite: replace an existing ``out`` (only once the new one is complete).
    """

    def __init__(self, out: str | Path, *, overwrite: bool = False):
        self.out = Path(out)
        if self.out.exists() and not overwrite:
            raise DatasetError(f"{self.out}: already exists (pass overwrite to replace it)")
        self.tmp: Path | None = None

    def __enter__(self) -> Path:
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = fresh_dir(self.out.parent, f".{self.out.name}.tmp-")
        return self.tmp

    def __exit__(
        self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None
    ) -> None:
        assert self.tmp is not None
        try:
            if kind is None:
                replace_dir(self.tmp, self.out)
        finally:
            shutil.rmtree(self.tmp, ignore_errors=True)
