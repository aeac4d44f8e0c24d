"""One call per ``staf edit`` command: read the source, apply the edit, write the model.

The command line parses its options and calls
:func:`pipeline.edit.commands.edit_command`, which makes them an :class:`EditOptions`
and calls :func:`run_edit`; everything else (which control field, reading the images,
the report, the output folder) is here.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import InputError

EDITS = ("normalize", "extrapolate", "control", "transfer", "synthesize")


@dataclass(frozen=True)
class EditOptions:
    """What each edit takes (``None``: not given). See ``staf edit EDIT --help``."""

    parameters: tuple[str, ...] | None = None
    # extrapolate
    range: tuple[float, float] | None = None
    clamp_map: Path | None = None
    # control: exactly one of mask, rate_image, heat_source, mesh
    mask: Path | None = None
    scale: float = 4.0
    rate_image: Path | None = None
    heat_source: tuple[float, float, float] | None = None
    mesh: Path | None = None
    mesh_prim: str | None = None
    offset_image: Path | None = None
    min_rate: float = 0.25
    max_rate: float = 2.0
    # transfer
    photo: Path | None = None
    align: bool = False
    absolute: bool = False
    # synthesize
    size: tuple[int, int] | None = None
    patch: int | None = None
    overlap: int | None = None
    seed: int = 0
    timing: str = "enlarge"


def run_edit(edit: str, source, out, options: EditOptions, *, overwrite: bool = False
             ) -> dict:
    """Apply ``edit`` to the model or asset ``source`` and write the model folder ``out``
    (with ``edit_report.json``); returns the report.

    Raises
    ------
    InputError
        For a bad edit, option or source, or an ``out`` that is the source; nothing
        is written then.
    """
    from ..core.color import read_image
    from ..core.folders import check_output_dir
    from . import edits
    from .quilting import synthesize

    if edit not in EDITS:
        raise InputError(f"edit must be one of {EDITS}, got {edit!r}")
    check_output_dir(out, overwrite=overwrite, inputs=[source])
    model = edits.load_model(source)
    parameters = list(options.parameters) if options.parameters else None
    report: dict = {}
    if edit == "normalize":
        edited = edits.normalize(model, parameters)
    elif edit == "extrapolate":
        if options.range is None:
            raise InputError("extrapolate: needs --range T0:T1")
        edited, report = edits.extrapolate(model, *options.range)
        maps = {k: report.pop(k) for k in ("enters", "leaves")}
        if options.clamp_map:
            from ..core.exr import write_exr
            from ..core.params import PARAMETER_NAMES

            write_exr(options.clamp_map, {f"{m}.{p}": maps[m][..., k] for m in maps
                                          for k, p in enumerate(PARAMETER_NAMES)})
    elif edit == "control":
        sources = [s for s in ("mask", "rate_image", "heat_source", "mesh")
                   if getattr(options, s) is not None]
        if len(sources) != 1:
            raise InputError("control: give exactly one of --mask, --rate-image, "
                             "--heat-source, --mesh")
        if options.mask is not None:
            field = edits.rates_from_mask(read_image(options.mask, linearize=False)[..., 0]
                                          > 0.5, scale=options.scale)
        elif options.rate_image is not None:
            field = edits.relative_field(
                read_image(options.rate_image, linearize=False)[..., 0],
                str(options.rate_image))
        elif options.heat_source is not None:
            field = edits.rates_from_heat_source(model.shape, *options.heat_source)
        else:
            from .mesh_rates import rates_from_mesh

            field = rates_from_mesh(model, options.mesh, prim=options.mesh_prim)
        offset = (read_image(options.offset_image, linearize=False)[..., 0]
                  if options.offset_image else None)
        edited = edits.control_rates(model, field, min_rate=options.min_rate,
                                     max_rate=options.max_rate, offset=offset,
                                     parameters=parameters, source=sources[0])
    elif edit == "transfer":
        if options.photo is None:
            raise InputError("transfer: needs --photo IMAGE")
        edited, report = edits.transfer(model, read_image(options.photo), align=options.align,
                                        match_brightness=not options.absolute)
    else:
        if options.size is None:
            raise InputError("synthesize: needs --size WxH")
        width, height = options.size
        edited, report = synthesize(model, (height, width), patch=options.patch,
                                    overlap=options.overlap, seed=options.seed,
                                    timing=options.timing)
    report = {"edit": edit, "source": str(source), **report}
    text = json.dumps(report, indent=2, default=_json_default)
    edited.write(out, overwrite=overwrite, extra_files={"edit_report.json": text + "\n"})
    return json.loads(text)


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serializable: {type(value).__name__}")
