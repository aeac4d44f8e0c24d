"""The project's data folders: the MaterialX library (``mtlx/``) and the USD schema
plugin (``usd_schemas/``).

In a checkout, and in the editable install ``make`` sets up, they are the
top-level folders beside ``pipeline/``, where they are edited. A built wheel
carries them inside the package as ``pipeline/_resources/<name>``
(``pyproject.toml``'s ``package-dir``), so a farm node or a Dask worker that
installs the wheel has both without a checkout.
"""

from __future__ import annotations

from pathlib import Path

#: The folders a wheel carries under ``pipeline/_resources/``.
RESOURCE_FOLDERS = ("mtlx", "usd_schemas")


def resource_dir(name: str) -> Path:
    """The folder ``name`` (one of :data:`RESOURCE_FOLDERS`): the installed package's copy,
    else the checkout's. Where neither exists, the checkout's path, which the reader
    that opens a file in it names in its error."""
    if name not in RESOURCE_FOLDERS:
        raise ValueError(f"no resource folder {name!r} (one of {', '.join(RESOURCE_FOLDERS)})")
    package = Path(__file__).resolve().parents[1]
    installed = package / "_resources" / name
    return installed if installed.is_dir() else package.parent / name
