"""A published version as one ``.usdz`` file (``staf package``, ``staf publish --usdz``).

The package holds the version's layers and textures with their relative paths
(``NAME.usda`` first, ``NAME_mtl.usdc``, ``NAME_geo.usdc``, ``textures/*.exr``),
stored uncompressed and 64-byte aligned as the usdz specification asks: it is
usd-core's ``UsdUtils.CreateNewUsdzPackage``. The manifest and report stay
out (usdz carries USD layers and textures only); instead every packaged file
is checked against the manifest's sha256, so a package is the verified
version byte for byte.

It is written to ``ROOT/NAME/packages/NAME_vNNN.usdz``, beside the version
stream and never inside a version: a version folder is immutable, and a file
added to it would fail ``staf verify``. The steps: the version is verified
against its manifest (a damaged version is never packaged); the package is
written to a temporary file in the destination folder and checked there
(:func:`package_problems`: the manifest's bytes, every layer and asset path
resolving inside the package, every ``pxr.UsdValidation`` validator on its
stage); only then is it renamed into place. An existing package is never
replaced, and a failure leaves nothing behind.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import zipfile
from pathlib import Path

from ..core.errors import InputError, StafError, ValidationError
from ..core.folders import atomic_output_file, read_json_object
from ..core.manifest import encapsulation_problems
from ..core.shading.usd_material import entry_layer
from ..core.stderr import captured_stderr
from ..core.usd_stage import usd_error_reason
from .asset import MANIFEST, VERSION_RE, _version_dir, check_name, verify
from .validate import validation_problems

#: The folder of a version stream's packages: ``ROOT/NAME/packages/NAME_vNNN.usdz``.
PACKAGES = "packages"
#: What of a version goes into its package: the file types usdz allows (its
#: FileExtensionValidator's layers and textures) that a version holds.
PACKAGED_SUFFIXES = (".usda", ".usdc", ".usd", ".exr", ".png", ".jpg", ".jpeg")


def package(version: str | os.PathLike, out: str | os.PathLike | None = None) -> Path:
    """Write the ``.usdz`` package of one published version; its path.

    Parameters
    ----------
    version
        A version folder or its entry layer; an asset (or shot stream) folder or
        its latest pointer ``NAME.usda``: the latest version.
    out
        The package file (``.usdz``); default ``STREAM/packages/NAME_vNNN.usdz``
        beside the version folders.

    Raises
    ------
    InputError
        Not a published version, a version that fails :func:`verify`, or an
        ``out`` that exists, is not ``.usdz`` or lies inside a version folder.
    ValidationError
        The package does not validate (nothing is written).
    StafError
        usd-core could not write it (nothing is written).
    """
    version_dir = _resolve(Path(version))
    verify(version_dir)
    entry = entry_layer(version_dir)
    name = check_name(entry.stem)
    default = out is None
    out = version_dir.parent / PACKAGES / f"{name}_{version_dir.name}.usdz" if default \
        else Path(out)
    _check_out(out)
    created = default and not out.parent.exists()
    if created:
        out.parent.mkdir()
    try:
        with atomic_output_file(out) as tmp:
            _write(entry, tmp, out)
            problems = [p.replace(str(tmp.absolute()), str(out)) for p in
                        package_problems(tmp, version_dir)]
            if problems:
                raise ValidationError(f"{out}: the package of {name} {version_dir.name} does "
                                      f"not validate ({len(problems)} problem(s); nothing "
                                      f"written): {problems[0]}")
            if out.exists():  # made by another run while this one wrote (same bytes)
                raise InputError(f"{out}: exists; a package is never replaced")
    except BaseException:
        if created:
            with contextlib.suppress(OSError):
                out.parent.rmdir()  # only when empty
        raise
    return out


def _resolve(path: Path) -> Path:
    """The version folder ``path`` names (:func:`~pipeline.publish.asset._version_dir`:
    a stream folder stands for its latest pointer)."""
    if not path.exists():
        raise InputError(f"{path}: no such asset")
    version_dir = _version_dir(path)
    if not VERSION_RE.fullmatch(version_dir.name):
        raise InputError(f"{path}: is neither a published version nor an asset's latest "
                         "pointer")
    return version_dir


def _check_out(out: Path) -> None:
    if out.suffix != ".usdz":
        raise InputError(f"{out}: a package's name must end in .usdz")
    if out.is_dir():
        raise InputError(f"{out}: is a folder")
    if out.exists():
        raise InputError(f"{out}: exists; a package is never replaced (remove it or pass "
                         "--out)")
    for folder in out.absolute().parents:
        if VERSION_RE.fullmatch(folder.name) and (folder / MANIFEST).is_file():
            raise InputError(f"{out}: inside the published version {folder}, which never "
                             "changes; write the package elsewhere")


def _write(entry: Path, tmp: Path, out: Path) -> None:
    from pxr import Sdf, Tf, UsdUtils

    try:
        with captured_stderr() as printed:
            ok = UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(entry.absolute())),
                                               str(tmp.absolute()))
    except Tf.ErrorException as exc:
        raise StafError(f"{out}: usd-core could not write the package "
                        f"({usd_error_reason(exc)})") from None
    if not ok or not tmp.is_file():
        reason = " ".join(printed[-1].split()) if printed else "no reason given"
        raise StafError(f"{out}: usd-core could not write the package ({reason})")


def package_problems(path: str | os.PathLike, version_dir: str | os.PathLike) -> list[str]:
    """Why the package at ``path`` is not the version ``version_dir`` as a usdz: one
    line per problem, empty when it is.

    Checked: each packaged file has the sha256 the version's manifest gives it and
    none of the version's layers or textures is missing; every layer and asset
    path the package's layers name (in every variant, not just the selected ones)
    resolves inside the package; every ``pxr.UsdValidation`` validator, the usdz
    ones among them (uncompressed, aligned, encapsulated, file types), passes on
    its stage (:func:`~pipeline.publish.validate.validation_problems`).
    """
    path = Path(path).absolute()
    version_dir = Path(version_dir)
    manifest = read_json_object(version_dir / MANIFEST)["files"]
    problems = []
    with zipfile.ZipFile(path) as z:
        members = {info.filename: info for info in z.infolist()}
        for member in members:
            if member not in manifest:
                problems.append(f"{path}[{member}]: not a file of {version_dir}")
            elif hashlib.sha256(z.read(member)).hexdigest() != manifest[member]:
                problems.append(f"{path}[{member}]: differs from {version_dir / member}")
    problems += [f"{version_dir / rel}: left out of the package" for rel in sorted(manifest)
                 if Path(rel).suffix.lower() in PACKAGED_SUFFIXES and rel not in members]
    problems += encapsulation_problems(path)
    try:
        problems += validation_problems(path)
    except InputError as exc:  # a stage that does not even open (a compressed member)
        problems.append(str(exc))
    return problems


def verify_package(path: str | os.PathLike) -> dict:
    """Re-check a ``.usdz`` package on its own (as delivered, with no version beside it)
    and, where it still sits in its stream's ``packages/`` beside the version it was
    made from, against that version's manifest.

    On its own: every member's bytes against the CRC-32 the zip stores for it, every
    dependency inside the package, every validator (:func:`package_problems` without
    the manifest).

    Raises
    ------
    InputError
        Naming the package (and the member) at fault: not a zip, a damaged member, a
        dependency outside it, a validator's finding.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such package")
    try:
        with zipfile.ZipFile(path) as z:
            damaged = z.testzip()
            members = len(z.infolist())
    except (zipfile.BadZipFile, OSError) as exc:
        raise InputError(f"{path}: not a readable .usdz package ({exc})") from None
    if damaged is not None:
        raise InputError(f"{path}[{damaged}]: damaged (its bytes do not match the CRC-32 the "
                         "package stores)")
    version_dir = _packaged_version(path)
    if version_dir is not None:
        problems = package_problems(path, version_dir)
    else:
        problems = encapsulation_problems(path)
        try:
            problems += validation_problems(path)
        except InputError as exc:
            problems.append(str(exc))
    if problems:
        raise InputError(problems[0] + (f" (and {len(problems) - 1} more)"
                                        if len(problems) > 1 else ""))
    return {"version": version_dir.name if version_dir else path.stem, "files": members,
            "against_manifest": version_dir is not None}


def _packaged_version(path: Path) -> Path | None:
    """The version ``STREAM/packages/NAME_vNNN.usdz`` was made from, if it is there."""
    stem = path.stem
    name, _, version = stem.rpartition("_")
    folder = path.parent.parent / version
    if path.parent.name == PACKAGES and name and VERSION_RE.fullmatch(version) and \
            (folder / MANIFEST).is_file():
        return folder
    return None


__all__ = ["PACKAGES", "encapsulation_problems", "package", "package_problems", "verify_package"]
