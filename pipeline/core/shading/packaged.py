"""Files inside USD packages (``.usdz``) for readers that take a file name only.

A texture of a packaged asset resolves to a package-relative path such as
``/x/NAME_v001.usdz[textures/Kd_A.exr]``: USD reads it through Ar, but
OpenImageIO and Mitsuba's bitmaps open files by name (OpenImageIO's Python
binding has no in-memory reader, ``IOProxy`` being C++ only). The file's bytes
come out through ``Ar.GetResolver().OpenAsset``, are written to a temporary
file and read from there: the same bytes, so the same pixels as from a
version folder. :func:`local_file` does it for one read (texture reading in
:mod:`~pipeline.core.shading.usd_material`), :class:`PackagedFiles` for files a
renderer opens later (the folder lives as long as the object).
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
import weakref
from collections.abc import Iterator
from pathlib import Path

from ..errors import InputError


def is_packaged(resolved: str) -> bool:
    """Whether ``resolved`` (an Ar resolved path) names a file inside a package."""
    from pxr import Ar

    return bool(resolved) and Ar.IsPackageRelativePath(resolved)


def extract(resolved: str, folder: Path) -> Path:
    """Copy the packaged file ``resolved`` into ``folder`` under its own name; the copy.

    Raises
    ------
    InputError
        When the package has no such file.
    """
    from pxr import Ar

    asset = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved))
    if not asset:
        raise InputError(f"{resolved}: cannot be read from its package")
    # The innermost name: a package inside a package ends with its own [file].
    target = folder / Path(Ar.SplitPackageRelativePathInner(resolved)[1]).name
    target.write_bytes(asset.GetBuffer())
    return target


@contextlib.contextmanager
def local_file(resolved: str) -> Iterator[str]:
    """A file name OpenImageIO can open for ``resolved``: itself, or for a packaged
    file a temporary copy, removed on leaving. An :class:`InputError` raised inside
    the block names ``resolved``, not the copy the user never sees."""
    if not is_packaged(resolved):
        yield resolved
        return
    with tempfile.TemporaryDirectory(prefix="staf-usdz-") as folder:
        copy = str(extract(resolved, Path(folder)))
        try:
            yield copy
        except InputError as exc:
            raise InputError(str(exc).replace(copy, resolved)) from None


class PackagedFiles:
    """Packaged files copied out for readers that open them later (a Mitsuba scene's
    bitmaps are loaded when the scene is built): :meth:`file` gives each a name that
    stays valid until :meth:`close` or until the object is garbage collected."""

    def __init__(self):
        self._folder: Path | None = None
        self._remove = None
        self._copies: dict[str, str] = {}

    def file(self, resolved: str) -> str:
        """``resolved`` itself, or for a packaged file its copy (made once)."""
        if not is_packaged(resolved):
            return resolved
        if resolved not in self._copies:
            if self._folder is None:
                self._folder = Path(tempfile.mkdtemp(prefix="staf-usdz-"))
                # Also when the object is collected or the process exits, without the
                # ResourceWarning TemporaryDirectory gives for an implicit cleanup.
                self._remove = weakref.finalize(self, shutil.rmtree, self._folder, True)
            # One subfolder per file: two packages may both hold textures/sky.exr.
            sub = self._folder / str(len(self._copies))
            sub.mkdir()
            self._copies[resolved] = str(extract(resolved, sub))
        return self._copies[resolved]

    def close(self) -> None:
        """Remove the copies (their names are no longer valid)."""
        if self._remove is not None:
            self._remove()
        self._folder = self._remove = None
        self._copies.clear()


__all__ = ["PackagedFiles", "extract", "is_packaged", "local_file"]
