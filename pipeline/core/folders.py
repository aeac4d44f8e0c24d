"""Folder outputs that appear whole or not at all."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path

from . import interrupts
from .errors import InputError


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _staging_prefix(prefix: str) -> str:
    # Host and process in the name: a later run can tell a dead run's folder from a
    # live one's (also on a shared filesystem) and clear it.
    return f"{prefix}{socket.gethostname()}-{os.getpid()}-"


def _owner_alive(name: str, prefix: str) -> bool:
    """Whether the process that made staging folder ``name`` may still be running."""
    host, _, rest = name[len(prefix):].rpartition("-")[0].rpartition("-")
    if host != socket.gethostname():
        return True  # another machine's: not ours to judge
    try:
        os.kill(int(rest), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, ValueError, OverflowError):
        return True
    return True


def clear_stale_staging(parent: Path, prefix: str) -> list[Path]:
    """Remove the ``prefix*`` staging folders in ``parent`` left by runs of this host that
    are no longer running (killed with SIGKILL, or their machine lost power)."""
    removed = []
    if not parent.is_dir():
        return removed
    for item in parent.iterdir():
        if item.name.startswith(prefix) and item.is_dir() and not item.is_symlink() \
                and not _owner_alive(item.name, prefix):
            shutil.rmtree(item, ignore_errors=True)
            removed.append(item)
    return removed


@contextlib.contextmanager
def staging_dir(parent: str | os.PathLike, prefix: str) -> Iterator[Path]:
    """A new, empty folder in ``parent`` to build an output in, removed on leaving unless
    it was renamed away; stale ones of the same ``prefix`` are cleared first.

    Created with the permissions of an ordinary ``mkdir`` (``0o777`` less the umask),
    so an output renamed from it is as readable as the rest of the studio's.
    """
    parent = Path(parent)
    parent.mkdir(parents=True, exist_ok=True)
    clear_stale_staging(parent, prefix)
    with interrupts.held():  # made and removed whole: an interrupt never leaves it behind
        staging = Path(tempfile.mkdtemp(prefix=_staging_prefix(prefix), dir=parent))
        os.chmod(staging, 0o777 & ~_umask())
    try:
        yield staging
    finally:
        with interrupts.held():
            if staging.exists():
                shutil.rmtree(staging, ignore_errors=True)


@contextlib.contextmanager
def atomic_output_dir(path: str | os.PathLike, *, overwrite: bool = False) -> Iterator[Path]:
    """Build a folder in a staging directory beside ``path``, then rename it in.

    On any exception (an interrupt included) the staging folder is removed and
    ``path`` is left as it was. An existing non-empty ``path`` is refused unless
    ``overwrite``; then the old folder is swapped out only after the new one is
    complete. The rename is the commit (:mod:`pipeline.core.interrupts`).

    Yields
    ------
    Path
        The staging folder to write into.
    """
    path = check_output_dir(path, overwrite=overwrite)
    with staging_dir(path.parent, f".{path.name}.staging-") as staging:
        yield staging
        swap_in(staging, path)


def swap_in(staging: Path, path: Path) -> None:
    """Put the complete folder ``staging`` at ``path`` (a folder there is replaced whole:
    renamed aside, the new one renamed in, the old one removed); the commit."""
    with interrupts.deferred():
        if path.is_dir():
            with staging_dir(path.parent, f".{path.name}.old-") as old:
                os.replace(path, old / "content")
                os.replace(staging, path)
        else:
            os.replace(staging, path)
        interrupts.record_committed(path)


def _internal(path: Path) -> bool:
    """Whether ``path`` lies in a hidden working folder (staging, parts), which no user reads."""
    return any(part.startswith(".") and part not in (".", "..") for part in path.parent.parts)


@contextlib.contextmanager
def atomic_output_file(path: str | os.PathLike, *, overwrite: bool = False) -> Iterator[Path]:
    """Write a file through a temporary name beside ``path`` and a rename.

    Yields the temporary path (same suffix, so writers that choose the format by
    it still do); removed on any exception. An existing ``path`` is refused
    unless ``overwrite``.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder")
    if path.exists() and not overwrite:
        raise InputError(f"{path}: exists (pass --overwrite)")
    if not path.parent.is_dir():
        raise InputError(f"{path.parent}: no such folder")
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}-{uuid.uuid4().hex[:8]}{path.suffix}")
    try:
        yield tmp
        with interrupts.deferred():
            os.replace(tmp, path)
            if not _internal(path):
                interrupts.record_committed(path)
    finally:
        with interrupts.held():
            tmp.unlink(missing_ok=True)


def check_output_dir(path: str | os.PathLike, *, overwrite: bool = False,
                     inputs=()) -> Path:
    """Refuse an output folder :func:`atomic_output_dir` would refuse; returns ``path``.

    Long jobs call it before they start, so a taken output is refused in the
    first second, not after an hour of fitting. ``inputs``: what the job reads;
    an output that is one of them, or holds or lies inside one, is refused even
    with ``overwrite`` (the job would replace what it reads).
    """
    path = Path(path)
    out = path.resolve()
    for source in inputs:
        src = Path(source).resolve()
        if out == src or out.is_relative_to(src) or src.is_relative_to(out):
            raise InputError(f"{path}: is the input {source} (or holds it); write the "
                             "output elsewhere")
    if path.exists() and not path.is_dir():
        raise InputError(f"{path}: exists and is not a folder")
    if path.is_dir() and any(path.iterdir()) and not overwrite:
        raise InputError(f"{path}: output folder exists and is not empty (pass --overwrite)")
    return path


def write_failure_reason(path: str | os.PathLike) -> str | None:
    """Why writing beside ``path`` fails, as the system would say it, for libraries
    (OpenEXR, OpenImageIO) that report a failed write without its cause."""
    folder = Path(path).parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        st = os.statvfs(folder)
    except OSError as exc:
        return exc.strerror
    if st.f_flag & os.ST_RDONLY:
        return os.strerror(30)  # EROFS
    if st.f_bavail == 0 or st.f_favail == 0:
        return os.strerror(28)  # ENOSPC
    if not os.access(folder, os.W_OK):
        return os.strerror(13)  # EACCES
    return None


def read_json_object(file: Path) -> dict:
    """Read a JSON object from ``file``; :class:`InputError` naming it otherwise."""
    if not file.is_file():
        raise InputError(f"{file}: missing")
    try:
        data = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{file}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise InputError(f"{file}: expected a JSON object")
    return data


def write_text_atomic(path: str | os.PathLike, text: str, *, overwrite: bool = True) -> Path:
    """Write ``text`` to ``path`` (its folder made if missing) by :func:`atomic_output_file`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output_file(path, overwrite=overwrite) as tmp:
        tmp.write_text(text)
    return path


def read_header(file: Path, fmt: str, version: int, what: str) -> dict:
    """Read a folder's JSON header and check its format name and version.

    Raises
    ------
    InputError
        Naming ``file`` when it is not a ``what`` header or is newer than
        this reader.
    """
    header = read_json_object(file)
    if header.get("format") != fmt:
        raise InputError(f"{file}: not a {what} folder (format {header.get('format')!r}, "
                         f"expected {fmt!r})")
    if header.get("version", 0) > version:
        raise InputError(f"{file}: format version {header['version']} is newer than this "
                         f"reader ({version})")
    return header
