"""A published version's files checked against its manifest before anything reads them.

A version ``ROOT/NAME/vNNN/`` (or ``ROOT/NAME/shots/SHOT/vNNN/``) holds
``manifest.json``: the sha256 of every file in it (``pipeline.publish`` writes it
and seals the files read-only). Every reader of a version checks it first
(:func:`check_version`: the files there, no others, each with its size and
digest): ``staf verify``, and the commands that use a version (``render``, whose
stage may bring several in; ``eval``, ``trim``, ``edit``, ``view``, through
:func:`pipeline.core.shading.usd_material.open_asset`; ``package``). A damaged file
is refused in one line naming it, with the other versions that share it (an
unchanged texture is a hard link to the earlier version's file).

Hashing is cheap beside what follows it (SHA-256 read 0.86 GB/s on one core of
the development machine: a 4K asset's textures, ~1 GB with their MIP levels, take
about a second against minutes of rendering), so every file is hashed, every MIP
level with it; a version checked once in a process is not hashed again while its
files' sizes, times and inodes stay the same.
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

from .errors import InputError
from .folders import read_json_object

MANIFEST = "manifest.json"
VERSION_RE = re.compile(r"^v(\d{3,})$")

#: Versions checked in this process: folder -> the (size, mtime_ns, inode) of its files.
_CHECKED: dict[Path, tuple] = {}


def sha256(path: str | os.PathLike) -> str:
    """The hex SHA-256 of a file, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def version_folder(path: str | os.PathLike) -> Path | None:
    """The published version ``path`` lies in (a ``vNNN`` folder holding a manifest), or
    None."""
    path = Path(path).absolute()
    for folder in (path, *path.parents):
        if VERSION_RE.fullmatch(folder.name) and (folder / MANIFEST).is_file():
            return folder
    return None


def _state(version_dir: Path, files) -> tuple:
    return tuple((rel, (st := (version_dir / rel).stat()).st_size, st.st_mtime_ns, st.st_ino)
                 for rel in sorted(files))


def check_version(version_dir: str | os.PathLike) -> dict:
    """Check a version's files against its manifest: each there, with its digest, and no
    file the manifest does not list.

    Returns
    -------
    ``{"version": its name, "files": how many}``.

    Raises
    ------
    InputError
        Naming the first missing, extra or altered file (and the other versions that
        share the altered one), or a manifest that is not one.
    """
    version_dir = Path(version_dir)
    manifest_path = version_dir / MANIFEST
    if not manifest_path.is_file():
        raise InputError(f"{version_dir}: not a published version (no {MANIFEST})")
    manifest = read_json_object(manifest_path)
    files = manifest.get("files")
    if not isinstance(files, dict) or not all(isinstance(v, str) for v in files.values()):
        raise InputError(f"{manifest_path}: no \"files\" object of path -> sha256")
    for rel in files:
        if not (version_dir / rel).is_file():
            raise InputError(f"{version_dir / rel}: missing from the published version")
    key = version_dir.resolve()
    state = _state(version_dir, files)
    if _CHECKED.get(key) != state:
        for rel, digest in files.items():
            path = version_dir / rel
            if sha256(path) != digest:
                raise InputError(f"{path}: checksum differs from the manifest (altered or "
                                 f"corrupt){_shared_note(path, version_dir)}")
        present = {str(p.relative_to(version_dir)) for p in version_dir.rglob("*")
                   if p.is_file()}
        extra = sorted(present - set(files) - {MANIFEST})
        if extra:
            raise InputError(f"{version_dir / extra[0]}: not in the manifest")
        _CHECKED[key] = state
    return {"version": manifest.get("asset_version", version_dir.name), "files": len(files)}


def _shared_note(path: Path, version_dir: Path) -> str:
    """``"; the same file in v001, v002"``: the other versions of the asset holding
    ``path`` itself (hard links), whom its damage reaches too."""
    stream = version_dir.parent
    root = stream.parent.parent if stream.parent.name == "shots" else stream
    st = path.stat()
    others = sorted(
        str(other.relative_to(root))
        for manifest in (*root.glob(f"v*/{MANIFEST}"), *root.glob(f"shots/*/v*/{MANIFEST}"))
        if (other := manifest.parent) != version_dir
        for file in other.rglob("*")
        if file.is_file() and (s := file.stat()).st_ino == st.st_ino and s.st_dev == st.st_dev)
    return f"; the same file (a hard link) in {', '.join(others)}" if others else ""


def check_package_members(path: str | os.PathLike) -> None:
    """Check every member of a ``.usdz`` against the CRC-32 its zip stores (a package
    carries no manifest of its own; ``staf verify`` checks one against its version's).

    Raises
    ------
    InputError
        Naming the package and the damaged member, or a package that is no zip.
    """
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            damaged = z.testzip()
    except (zipfile.BadZipFile, OSError) as exc:
        raise InputError(f"{path}: not a readable .usdz package ({exc})") from None
    if damaged is not None:
        raise InputError(f"{path}[{damaged}]: damaged (its bytes do not match the CRC-32 the "
                         "package stores)")


def check_published_layers(path: str | os.PathLike, *, depth: int = 8,
                           opened: list | None = None) -> list[Path]:
    """Before a stage is opened: :func:`check_version` the version ``path`` lies in and
    every version its layers reach (references, payloads, sublayers, through layers
    that are not in a version, such as a shot or a latest pointer, to ``depth`` levels);
    the versions checked. A damaged layer is named by its manifest, not by the parse
    error it would cause; a version's own layers are checked with it, not opened.

    ``opened``: a list the layers read on the way are appended to; a caller that holds
    it while it opens the stage has them parsed once, not twice (USD's layer registry
    gives the stage the same layers)."""
    from pxr import Sdf, Tf

    checked: list[Path] = []
    seen: set[Path] = set()
    opened = [] if opened is None else opened
    # A loop, not a recursive closure: a closure that calls itself is a reference cycle
    # that would keep ``opened``'s layers alive, in USD's registry, until the garbage
    # collector runs (and a publish restamping its staged layers then finds them taken).
    todo = [(Path(path).absolute(), 0)]
    while todo:
        file, level = todo.pop()
        if file in seen or level > depth or not file.is_file():
            continue
        seen.add(file)
        folder = version_folder(file)
        if folder is not None:
            if folder not in checked:
                check_version(folder)
                checked.append(folder)
            continue
        if file.suffix.lower() not in (".usd", ".usda", ".usdc"):
            continue
        try:
            layer = Sdf.Layer.FindOrOpen(str(file))
        except Tf.ErrorException:
            layer = None
        if layer is None:
            continue  # a layer USD cannot read: the stage's own open says why
        opened.append(layer)
        todo += [(Path(layer.ComputeAbsolutePath(dependency)).absolute(), level + 1)
                 for dependency in layer.GetCompositionAssetDependencies()
                 if dependency and not dependency.startswith("@")]
    return checked


def encapsulation_problems(path: str | os.PathLike) -> list[str]:
    """Layers and assets the package at ``path`` depends on that do not resolve inside it
    (``UsdUtils.ComputeAllDependencies``: every layer, reference, payload and asset
    attribute, variants included)."""
    from pxr import Ar, Sdf, UsdUtils

    from .stderr import captured_stderr

    path = Path(path).absolute()
    with captured_stderr():
        layers, assets, unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(str(path)))
    problems = [f"{path}: {p} does not resolve" for p in unresolved]
    for dependency in [layer.identifier for layer in layers] + list(assets):
        if dependency == str(path):
            continue
        if not (Ar.IsPackageRelativePath(dependency) and
                Path(Ar.SplitPackageRelativePathOuter(dependency)[0]) == path):
            problems.append(f"{path}: depends on {dependency}, outside the package")
    return problems


def check_used_versions(stage) -> list[Path]:
    """:func:`check_version` every published version a stage's layers come from (a shot's
    referenced assets, an asset's own version); every ``.usdz`` they come out of,
    :func:`check_package_members` and self-contained (:func:`encapsulation_problems`:
    a texture path to a file of this host is refused, not read); the versions and
    packages checked."""
    from pxr import Ar

    checked = []
    for layer in stage.GetUsedLayers():
        path = layer.realPath
        if path and Ar.IsPackageRelativePath(path):
            package = Path(Ar.SplitPackageRelativePathOuter(path)[0])
            if package not in checked:
                check_package_members(package)
                outside = encapsulation_problems(package)
                if outside:  # a texture read from this host is not the package's
                    raise InputError(outside[0] + (f" (and {len(outside) - 1} more)"
                                                   if len(outside) > 1 else ""))
                checked.append(package)
            continue
        folder = version_folder(path) if path else None
        if folder is not None and folder not in checked:
            check_version(folder)
            checked.append(folder)
    return checked
