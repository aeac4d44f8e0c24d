"""The publishing stage's ``staf`` commands: ``publish``, ``trim``, ``verify``, ``package``.

One function per command, called by :mod:`pipeline.cli.publish` with the parsed
arguments; each does the whole job and returns the
:class:`~pipeline.core.outcome.Outcome` the command line shows. (Importing this
package registers the USD schema: the command line imports it when a command runs.)
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..core.errors import InputError, StafError
from ..core.outcome import Outcome


def publish_command(model_dir: str | os.PathLike, name: str, root: str | os.PathLike, *,
                    for_scene: str | os.PathLike | None = None, resolution: int | None = None,
                    usdz: bool = False, preview_keyframes=(0.0, 0.25, 0.5, 0.75, 1.0),
                    preview_size: int = 256, display_budget: float = 0.5,
                    lossy: bool = True) -> Outcome:
    """``staf publish``: the model folder as the next version of asset ``name`` under
    ``root`` (:func:`pipeline.publish.asset.publish`), then with ``usdz`` packaged
    (:func:`pipeline.publish.package.package`).

    Returns
    -------
    Outcome
        The entry layer, its version and the package.

    Raises
    ------
    StafError
        A failed publish (nothing integrated), or a failed package of the version
        that stands (said so).
    """
    from .asset import publish

    entry = publish(model_dir, name, root, for_scene=for_scene, resolution=resolution,
                    preview_keyframes=preview_keyframes, preview_size=preview_size,
                    display_budget=display_budget, lossy=lossy)
    packaged = None
    if usdz:
        from .package import package

        try:
            packaged = package(entry)
        except StafError as exc:  # the version stands: say so, not just what failed
            raise type(exc)(f"{entry.parent}: published, but not packaged: {exc}") from None
    return Outcome({"entry": str(entry), "version": entry.parent.name,
                    **({"package": str(packaged)} if packaged else {})},
                   "\n".join(map(str, (entry, *((packaged,) if packaged else ())))))


def trim_command(asset: str | os.PathLike, scene: str | os.PathLike, *,
                 resolution: int | None = None) -> Outcome:
    """``staf trim``: a published version trimmed for the shot ``scene`` into
    ``ROOT/NAME/shots/SHOT`` (:func:`pipeline.publish.asset.trim`).

    Returns
    -------
    Outcome
        The entry layer, its version and what was left out.
    """
    from .asset import trim

    entry = trim(asset, scene, resolution=resolution)
    report = json.loads((entry.parent / "report.json").read_text())["trim"]
    left_out = report["bytes_left_out"]
    said = (f"left out {left_out / 2**20:.2f} MiB of the maps and curves (texels "
            f"{'x'.join(map(str, report['shape']))})" if left_out > 0 else
            "left out nothing: the shot reaches every curve sample at full resolution")
    return Outcome({"entry": str(entry), "version": entry.parent.name,
                    "bytes_left_out": left_out}, f"{entry}\n{said}")


def verify_command(asset: Path, *, repair: bool = False) -> Outcome:
    """``staf verify``: a published version, stream or ``.usdz`` package re-checked
    against its manifest (:func:`pipeline.publish.asset.verify_stream`,
    :func:`pipeline.publish.package.verify_package`); with ``repair``, a stream's
    lagging latest pointer mended."""
    from .asset import verify_stream
    from .package import verify_package

    asset = Path(asset)
    if asset.suffix == ".usdz":
        if repair:
            raise InputError(f"{asset}: --repair mends a stream's latest pointer; a "
                             "package is never changed")
        result = verify_package(asset)
    else:
        result = verify_stream(asset, repair=repair)
    lines = [f"{asset}: {result['version']} intact ({result['files']} files)"]
    if result.get("repaired"):
        was, now = result["repaired"]
        lines.append(f"{asset}: latest pointed to {was}; now to {now}")
    return Outcome(result, "\n".join(lines))


def package_command(asset: str | os.PathLike, out: str | os.PathLike | None = None
                    ) -> Outcome:
    """``staf package``: a published version as one ``.usdz`` file
    (:func:`pipeline.publish.package.package`)."""
    from .package import package

    path = package(asset, out)
    return Outcome({"path": str(path), "bytes": path.stat().st_size}, str(path))
