"""Plain answers about paths: why a path is not a readable file, whether a folder takes writes,
and staging names that carry their writer's pid, so that a later command can sweep what a killed
writer left behind (and only that: a live writer's staging file is its own).
"""

from __future__ import annotations

import errno
import os
import secrets
import shutil
from pathlib import Path

from bosa.errors import UserError

STAGING_PREFIX = ".bosa-"


def not_a_file(path: Path) -> str:
    """Why `path` is no file to read: a folder, a link loop, a dangling link or nothing at all."""
    if path.is_dir():
        return "is a folder, not a dataset file"
    if path.is_symlink():
        try:
            path.resolve(strict=True)
        except RuntimeError:
            return "is a symbolic link loop"
        except OSError as err:
            return "is a symbolic link loop" if err.errno == errno.ELOOP else f"is a symbolic link to a missing {os.readlink(path)}"
    return "no such file"


def need_writable(folder: Path, dest: Path) -> None:
    """Refuse a write into a read-only `folder` before counting its free space."""
    if not os.access(folder, os.W_OK):
        raise UserError(f"{dest}: {folder} is read-only (or not writable by this user)")


def staging_name(name: str) -> str:
    """A staging file's or folder's name for `name`: `.bosa-PID-HEX-NAME`, pid first."""
    return f"{STAGING_PREFIX}{os.getpid()}-{secrets.token_hex(4)}-{name}"


def _writer(name: str) -> int | None:
    """The pid in a staging name (None: not one)."""
    pid = name.removeprefix(STAGING_PREFIX).partition("-")[0] if name.startswith(STAGING_PREFIX) else ""
    return int(pid) if pid.isdigit() else None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def sweep_staging(folder: Path) -> list[Path]:
    """Remove the staging files and folders in `folder` whose writer is gone; what was removed."""
    removed = []
    if not folder.is_dir():
        return removed
    for entry in folder.iterdir():
        pid = _writer(entry.name)
        if pid is None or _alive(pid):
            continue
        shutil.rmtree(entry, ignore_errors=True) if entry.is_dir() and not entry.is_symlink() else entry.unlink(missing_ok=True)
        removed.append(entry)
    return removed


def zip_intact(path: Path) -> bool:
    """Whether the .npz (zip) `path` exists and every member passes its CRC-32: a cut-short or
    damaged cached dataset is noticed, and rebuilt, instead of failing to load."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            return z.testzip() is None
    except (OSError, zipfile.BadZipFile, EOFError, ValueError):
        return False


def digests(folder: Path, names) -> dict[str, str]:
    """The sha256 of each file `names` (relative to `folder`) names."""
    import hashlib

    return {str(name): hashlib.sha256((folder / name).read_bytes()).hexdigest() for name in names}


def matches(folder: Path, expected: dict[str, str]) -> bool:
    """Whether every file of `expected` (relative name -> sha256) is in `folder` with that digest."""
    try:
        return digests(folder, expected) == expected
    except OSError:
        return False
