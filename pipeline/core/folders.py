"""Folder outputs that appear whole or not at all."""

from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import os
import re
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
    return _running(host, rest)


def _running(host: str, pid: str) -> bool:
    """Whether process ``pid`` of ``host`` may still be running (another machine's, or one
    this process may not signal, is taken as running: not ours to judge)."""
    if host != socket.gethostname():
        return True
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, ValueError, OverflowError):
        return True
    return True


#: Any output's working name: ``.NAME.staging-HOST-PID-X``, ``.NAME.old-...``,
#: ``.STEM.tmp-HOST-PID-XXXXXXXX.SUFFIX``; a publish's ``.staging-HOST-PID-X``.
_WORKING = re.compile(r"^\.(?:.+?\.)?(?:staging|old|tmp)-(?P<host>.+)-(?P<pid>\d+)-[^-]+$")


def _stale(name: str, prefix: str) -> bool:
    """Whether ``name`` is a working name (``prefix*``, or any output's) of a run of this
    host that is no longer running."""
    if name.startswith(prefix):
        return not _owner_alive(name, prefix)
    m = _WORKING.match(name)
    return m is not None and not _running(m["host"], m["pid"])


def clear_stale_staging(parent: Path, prefix: str) -> list[Path]:
    """Remove the staging folders and temporary files in ``parent`` (``prefix*``, and
    every other output's there) left by runs of this host that are no longer running
    (killed with SIGKILL, or their machine lost power)."""
    removed = []
    if not parent.is_dir():
        return removed
    for item in parent.iterdir():
        if item.is_symlink() or not _stale(item.name, prefix):
            continue
        if item.is_dir():
            shutil.rmtree(item, ignore_errors=True)
        else:
            item.unlink(missing_ok=True)
        removed.append(item)
    return removed


#: ``renameat2``'s flag that makes a rename fail with EEXIST instead of replacing.
_RENAME_NOREPLACE = 1
_AT_FDCWD = -100


def _load_renameat2():
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return None
    fn.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                   ctypes.c_uint)
    return fn


#: glibc's ``renameat2`` (2.28+), or None: then :func:`rename_new` links or claims.
_renameat2 = _load_renameat2()


def rename_new(src: str | os.PathLike, dst: str | os.PathLike) -> None:
    """Rename ``src`` (a file or folder) to ``dst`` only if nothing is at ``dst``.

    The claim every output's commit makes: of two runs that commit to one path, one
    wins and the other gets :class:`FileExistsError`, never a silent replacement.

    - ``renameat2(RENAME_NOREPLACE)`` where the file system has it (Linux 3.15+ on
      ext4, xfs, btrfs, tmpfs): one atomic step.
    - Elsewhere (NFS, whose client answers EINVAL; an older C library): a file is
      hard-linked to ``dst`` and its old name removed; a folder claims ``dst`` with
      ``mkdir`` and is renamed over that empty folder. ``link`` and ``mkdir`` fail
      atomically on a taken name on every POSIX file system, NFS included; a reader can
      see the claimed folder empty for the instant before the rename.

    Raises
    ------
    FileExistsError
        Naming ``dst``, when something is there; ``src`` is left as it was.
    """
    src, dst = os.fsencode(src), os.fsencode(dst)
    if _renameat2 is not None:
        if _renameat2(_AT_FDCWD, src, _AT_FDCWD, dst, _RENAME_NOREPLACE) == 0:
            return
        err = ctypes.get_errno()
        if err not in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
            raise OSError(err, os.strerror(err), os.fsdecode(dst)) if err != errno.EEXIST \
                else FileExistsError(err, os.strerror(err), os.fsdecode(dst))
    if os.path.isdir(src) and not os.path.islink(src):
        os.mkdir(dst)  # FileExistsError: taken
        try:
            os.rename(src, dst)
        except BaseException as exc:
            if isinstance(exc, OSError) and exc.errno in (errno.ENOTEMPTY, errno.EEXIST):
                # Our claim, empty for an instant, gave way to another run's commit (an
                # empty folder at an output is a user's, and gives way: swap_in): the
                # name is theirs now, and so is what is in it.
                raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST),
                                      os.fsdecode(dst)) from None
            with contextlib.suppress(OSError):
                os.rmdir(dst)
            raise
    else:
        os.link(src, dst, follow_symlinks=False)  # FileExistsError: taken
        os.unlink(src)


@contextlib.contextmanager
def staging_dir(parent: str | os.PathLike, prefix: str) -> Iterator[Path]:
    """A new, empty folder in ``parent`` to build an output in, removed on leaving unless
    it was renamed away; stale ones (this ``prefix``'s and every other output's there)
    are cleared first.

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
        swap_in(staging, path, overwrite=overwrite)


def _taken(path: Path) -> InputError:
    return InputError(f"{path}: appeared while this run wrote it (another run's output?); "
                      "it was left as it is (pass --overwrite to replace it)")


def swap_in(staging: Path, path: Path, *, overwrite: bool) -> None:
    """Put the complete folder ``staging`` at ``path``; the commit.

    ``overwrite``: a folder there is replaced whole (renamed aside, the new one renamed
    in, the old one removed). Otherwise ``path`` is claimed (:func:`rename_new`): an
    empty folder there gives way, anything else, made since the run checked its output
    (another run's), is kept and the run fails naming it.
    """
    with interrupts.deferred():
        if overwrite and path.is_dir():
            with staging_dir(path.parent, f".{path.name}.old-") as old:
                os.replace(path, old / "content")
                os.replace(staging, path)
        elif overwrite:
            os.replace(staging, path)
        else:
            if path.is_dir() and not path.is_symlink():
                with contextlib.suppress(OSError):  # only while empty: a user's new folder
                    path.rmdir()
            try:
                rename_new(staging, path)
            except FileExistsError:
                raise _taken(path) from None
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
    prefix = f".{path.stem}.tmp-"
    clear_stale_staging(path.parent, prefix)
    tmp = path.with_name(f"{_staging_prefix(prefix)}{uuid.uuid4().hex[:8]}{path.suffix}")
    try:
        yield tmp
        with interrupts.deferred():
            if overwrite:
                os.replace(tmp, path)
            else:
                try:
                    rename_new(tmp, path)
                except FileExistsError:
                    raise _taken(path) from None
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
