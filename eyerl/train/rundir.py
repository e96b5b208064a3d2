"""A run directory belongs to one run at a time, and never mixes two runs.

:func:`claim_run_dir` is called once a run's configuration has been checked, before anything
is written:

* ``--out`` already holding a run is refused unless ``--resume`` (continue it) or
  ``--overwrite`` (replace it; only an eyerl run directory, recognised by its config.json, is
  ever deleted);
* RUN_DIR/run.lock is created holding the owner's pid and host; a second run into the same
  directory is refused with the owner's pid. A lock whose process is gone (or one left in
  this process by a run that ended without releasing it) is stale: it is taken over with a
  message saying so.

The recipes decorate their ``main`` with :func:`owns_run_dir`, which checks the config, claims
the directory and releases it however ``main`` ends. The config is written with
:func:`write_run_config` only after a resumed checkpoint loaded.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import shutil
import socket
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Protocol, TypeVar

from eyerl.errors import UsageError
from eyerl.io import write_bytes

__all__ = [
    "CONFIG_FILE",
    "LOCK_FILE",
    "RunDirConfig",
    "RunDirError",
    "claim_run_dir",
    "is_run_dir",
    "owns_run_dir",
    "write_run_config",
]

LOCK_FILE = "run.lock"
CONFIG_FILE = "config.json"
_HELD: set[Path] = set()  # run directories this process holds right now


class RunDirError(UsageError):
    """A run directory cannot be used for this run (in use, or holding another run)."""


class RunDirConfig(Protocol):
    """What :func:`owns_run_dir` reads off a recipe's config."""

    @property
    def out(self) -> Path: ...

    @property
    def resume(self) -> bool: ...

    @property
    def overwrite(self) -> bool: ...


C = TypeVar("C", bound=RunDirConfig)
R = TypeVar("R")


def is_run_dir(path: Path) -> bool:
    """True when ``path`` holds an eyerl run (a config.json written by a recipe)."""
    config = path / CONFIG_FILE
    try:
        return isinstance(json.loads(config.read_text()).get("recipe"), str)
    except (OSError, ValueError, AttributeError):
        return False


def _holds_a_run(path: Path) -> bool:
    return path.is_dir() and any(p.name != LOCK_FILE for p in path.iterdir())


def _check_target(out: Path, *, resume: bool, overwrite: bool) -> None:
    if resume and overwrite:
        raise RunDirError("--resume and --overwrite exclude each other", "pick one")
    if out.exists() and not out.is_dir():
        raise RunDirError(f"--out {out}: exists and is not a directory")
    if not _holds_a_run(out) or resume:
        return
    if not overwrite:
        raise RunDirError(
            f"--out {out}: already holds a run",
            "--resume continues it, --overwrite replaces it, or pick another --out",
        )
    if not is_run_dir(out):
        raise RunDirError(
            f"--out {out}: --overwrite only replaces an eyerl run directory (with a "
            f"{CONFIG_FILE} written by a recipe), and this folder holds other files",
            "pick another --out",
        )


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, someone else's
        return True
    return True


def _read_lock(lock: Path) -> dict[str, Any]:
    try:
        owner = json.loads(lock.read_text())
        return owner if isinstance(owner, dict) else {}
    except (OSError, ValueError):
        return {}  # half-written by a process killed while creating it: stale


def _is_stale(out: Path, owner: dict[str, Any]) -> bool:
    pid, host = owner.get("pid"), owner.get("host")
    if not isinstance(pid, int):
        return True
    if host not in (None, socket.gethostname()):
        return False  # another machine's process: cannot tell, so it is in use
    if pid == os.getpid():
        return out.resolve() not in _HELD
    return not _pid_alive(pid)


def _take_lock(out: Path) -> Path:
    lock = out / LOCK_FILE
    content = json.dumps({"pid": os.getpid(), "host": socket.gethostname()}).encode()
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            owner = _read_lock(lock)
            if not _is_stale(out, owner):
                raise RunDirError(
                    f"--out {out}: in use by process {owner.get('pid')} on "
                    f"{owner.get('host')} (lock file {lock})",
                    "wait for that run to end, or pick another --out",
                ) from None
            print(
                f"{out}: removing a stale lock left by process {owner.get('pid', '?')}, "
                "which is no longer running",
                file=sys.stderr,
            )
            lock.unlink(missing_ok=True)
            continue
        with os.fdopen(fd, "wb") as f:
            f.write(content)
        return lock
    raise RunDirError(f"--out {out}: could not take the lock {lock}", "try again")


@contextlib.contextmanager
def claim_run_dir(out: Path, *, resume: bool = False, overwrite: bool = False) -> Iterator[Path]:
    """Hold ``out`` for one run (see the module docstring); yields it, releases on exit."""
    out = Path(out)
    _check_target(out, resume=resume, overwrite=overwrite)
    out.mkdir(parents=True, exist_ok=True)
    lock = _take_lock(out)
    key = out.resolve()
    _HELD.add(key)
    try:
        if overwrite and not resume:
            for child in out.iterdir():
                if child.name != LOCK_FILE:
                    shutil.rmtree(child) if child.is_dir() else child.unlink()
        yield out
    finally:
        _HELD.discard(key)
        lock.unlink(missing_ok=True)


def owns_run_dir(
    check: Callable[[C], None] | None = None, *, only_rank_zero: bool = True
) -> Callable[[Callable[..., R]], Callable[..., R]]:
    """Decorate a recipe's ``main(cfg, ...)``: ``check(cfg)`` first (validate everything before
    the first write), then hold ``cfg.out`` while ``main`` runs. Under torchrun only rank 0
    (``RANK``) holds it."""

    def decorate(main: Callable[..., R]) -> Callable[..., R]:
        @functools.wraps(main)
        def run(cfg: C, *args: Any, **kwargs: Any) -> R:
            if check is not None:
                check(cfg)
            if only_rank_zero and os.environ.get("RANK", "0") != "0":
                return main(cfg, *args, **kwargs)
            with claim_run_dir(cfg.out, resume=cfg.resume, overwrite=cfg.overwrite):
                return main(cfg, *args, **kwargs)

        return run

    return decorate


def write_run_config(out: Path, config: dict[str, Any], name: str = CONFIG_FILE) -> Path:
    """Write RUN_DIR/``name`` atomically (call it after a resumed checkpoint has loaded)."""
    return write_bytes(Path(out) / name, json.dumps(config, indent=2).encode())
