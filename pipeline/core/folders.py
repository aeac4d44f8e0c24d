"""Folder outputs that appear whole or not at all."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from .errors import InputError


@contextlib.contextmanager
def atomic_output_dir(path: str | os.PathLike, *, overwrite: bool = False) -> Iterator[Path]:
    """Build a folder in a staging directory beside ``path``, then rename it in.

    On any exception the staging folder is removed and ``path`` is left as it
    was. An existing non-empty ``path`` is refused unless ``overwrite``; then
    the old folder is swapped out only after the new one is complete.

    Yields
    ------
    Path
        The staging folder to write into.
    """
    path = check_output_dir(path, overwrite=overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{path.name}.staging-", dir=path.parent))
    try:
        yield staging
        if path.is_dir():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=path.parent))
            os.replace(path, old / "content")
            os.replace(staging, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(staging, path)
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)


def check_output_dir(path: str | os.PathLike, *, overwrite: bool = False) -> Path:
    """Refuse an output folder :func:`atomic_output_dir` would refuse; returns ``path``.

    Long jobs call it before they start, so a taken output is refused in the
    first second, not after an hour of fitting.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{path}: exists and is not a folder")
    if path.is_dir() and any(path.iterdir()) and not overwrite:
        raise InputError(f"{path}: output folder exists and is not empty (pass --overwrite)")
    return path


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
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise InputError(f"{path}: exists (pass --overwrite)")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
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
