"""The fitting stage's ``staf`` commands: ``fit staf``, ``fit brdf``, ``bench fit``.

One function per command, called by :mod:`pipeline.cli.fit` with the parsed
arguments; each does the whole job (folders checked, the fit run here or on a
cluster, the model written) and returns the :class:`~pipeline.core.outcome.Outcome`
the command line shows. Light to import: the fits (numpy, scipy, their kernels) load
inside, when a command runs, so the command line's start-up does not wait for them.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..core.errors import InputError
from ..core.outcome import Outcome


def fit_progress():
    """The progress bar of a STAF fit (pixels), as ``staf fit staf`` and the demo show it."""
    from ..core.progress import named_progress

    return named_progress("fit", "px", unit_scale=True)


def fit_staf_command(tsv_dir: str | os.PathLike, out: str | os.PathLike, *, knobs: dict,
                     curves: str = "1", report: str | os.PathLike | None = None,
                     scheduler: str | None = None, workers: int | None = None,
                     overwrite: bool = False) -> Outcome:
    """``staf fit staf``: fit the STAF model to the TSV-BRDF folder ``tsv_dir`` into the
    model folder ``out`` (with ``fit_report.json``).

    Parameters
    ----------
    tsv_dir, out
        The TSV-BRDF folder read and the model folder written.
    knobs
        :class:`~pipeline.fit.options.FitOptions` fields; the options are made (and
        checked) only after the inputs are, so a bad folder is reported first.
    curves
        ``"1"`` (the paper's model), a number of curve sets, or ``"auto"``.
    report
        Also write the JSON fit report to this file.
    scheduler, workers
        Fit on this Dask cluster, or on a local one of this many processes (one
        curve set only).
    overwrite
        Replace an existing ``out`` (atomically).

    Returns
    -------
    Outcome
        The report (with ``"model"``) and the fit table.

    Raises
    ------
    InputError
        A bad option or input; nothing is written then.
    """
    from concurrent.futures import ThreadPoolExecutor

    from ..core.folders import check_output_dir, write_text_atomic
    from ..core.tsv import TsvBrdf
    from . import parts as fit_parts
    from .options import FitOptions
    from .tiles import fits_in_memory

    check_output_dir(out, overwrite=overwrite, inputs=[tsv_dir])
    if report is not None and Path(report).is_dir():
        raise InputError(f"{report}: --report is a folder (give a file name)")
    distributed = bool(workers or scheduler)
    if curves != "1" and distributed:
        raise InputError("--workers/--scheduler run the one-curve fit only, for now "
                         "(drop them or use --curves 1)")
    try:
        n_curves = curves if curves == "auto" else int(curves)
    except ValueError:
        raise InputError(f"--curves {curves!r}: expected auto or a number") from None
    parts = None
    header = TsvBrdf.read_header(tsv_dir) if curves == "1" else None
    in_memory = header is None or (not distributed and fits_in_memory(header))
    with ThreadPoolExecutor(max_workers=1) as reader:
        # The frames decode (OpenEXR releases the GIL) on the other core while the
        # fit's modules import.
        stack = reader.submit(TsvBrdf.read, tsv_dir) if in_memory else None
        from .report import format_fit_table
        from .staf_fit import fit_staf

        tsv = stack.result() if stack is not None else None
    if header is not None and tsv is not None:
        # A stack that fits in memory is fitted from it: staging it to disk as bands
        # (and reading them back) cost more than the fit of a small sample.
        model, fit_report = fit_staf(tsv, FitOptions(**knobs), progress=fit_progress())
        data = fit_report.to_json()
    elif header is not None:
        from ..core.cluster import dask_client

        # Too large to hold, or fitted on a cluster: the folder is read band by band
        # (here or on the workers), and no process holds the whole stack.
        parts = fit_parts.parts_dir(out)
        with fit_parts.kept_for_rerun(parts, after_crash=distributed), \
                dask_client(scheduler, workers) as client:
            model, fit_report = fit_staf(header, FitOptions(**knobs), progress=fit_progress(),
                                         client=client, parts_dir=parts)
        data = fit_report.to_json()
    else:
        from .multi import curves_json, fit_staf_curves

        model, multi = fit_staf_curves(tsv, n_curves, FitOptions(**knobs),
                                       progress=fit_progress())
        fit_report = multi["fit"]
        full = curves_json(multi)
        data = {**full.pop("fit"), "curves": full}
    text = json.dumps(data, indent=2) + "\n"
    model.write(out, overwrite=overwrite, extra_files={"fit_report.json": text})
    if parts is not None:
        fit_parts.done(parts)
    if report:
        write_text_atomic(report, text)
    lines = [format_fit_table(fit_report)]
    if "curves" in data:
        lines.append(f"curve sets: {data['curves']['curves']} ({data['curves']['reason']})")
    lines.append(f"model written to {out}")
    return Outcome({"model": str(out), **data}, "\n".join(lines))


def fit_brdf_command(capture_dir: str | os.PathLike, out: str | os.PathLike, *,
                     texels: int | None = None, sample_size_m: float | None = None,
                     mirror_exclusion_deg: float = 30.0, scheduler: str | None = None,
                     workers: int | None = None, overwrite: bool = False) -> Outcome:
    """``staf fit brdf``: fit the TSV-BRDF of the calibrated capture ``capture_dir`` into
    the TSV-BRDF folder ``out`` (:func:`pipeline.fit.brdf_fit.fit_brdf`), here or on a
    Dask cluster (``scheduler``, or ``workers`` local processes).

    Returns
    -------
    Outcome
        Frames, texels, wall time and the shares of determined texels.
    """
    from ..core.cluster import dask_client
    from ..core.folders import check_output_dir
    from ..core.progress import progress_bar
    from . import parts as fit_parts
    from .brdf_fit import BrdfOptions, fit_brdf, write_brdf

    check_output_dir(out, overwrite=overwrite, inputs=[capture_dir])
    options = BrdfOptions(texels=texels, sample_size_m=sample_size_m,
                          mirror_exclusion_deg=mirror_exclusion_deg)
    # Per-frame results of a cluster run, kept until the folder is written: a rerun
    # after a crash picks them up.
    parts = fit_parts.parts_dir(out)
    with fit_parts.kept_for_rerun(parts, after_crash=True), \
            dask_client(scheduler, workers) as client:
        tsv, report = fit_brdf(capture_dir, options,
                               progress=progress_bar("fit brdf", "frame"), client=client,
                               parts_dir=parts)
    write_brdf(tsv, report, out, overwrite=overwrite)
    fit_parts.done(parts)
    summary = {"out": str(out), "frames": tsv.n_frames, "texels": report["texels"],
               "wall_s": report["wall_s"],
               "kd_valid": float(tsv.valid[..., 0].mean()),
               "specular_determined": float(tsv.valid[..., 3].mean())}
    return Outcome(summary, f"fitted {summary['frames']} frames at {summary['texels']}x"
                            f"{summary['texels']} texels in {summary['wall_s']:.1f} s: Kd "
                            f"valid {summary['kd_valid']:.1%}, Ks/sigma determined "
                            f"{summary['specular_determined']:.1%} -> {out}")


def bench_fit_command(out: str | os.PathLike, *, size: int, frames: int, process: str,
                      quick: bool = False) -> Outcome:
    """``staf bench fit``: sweep the fit's speed/accuracy knobs
    (:func:`pipeline.fit.bench.run_fit_sweep`) into ``out``.

    Returns
    -------
    Outcome
        The sweep's result, and its table (``fit_sweep.md``) with the files written.
    """
    from .bench import run_fit_sweep

    result = run_fit_sweep(Path(out), size=size, frames=frames, process=process, quick=quick)
    return Outcome(result, (Path(out) / "fit_sweep.md").read_text() +
                   f"\nwrote {out}/fit_sweep.json, fit_sweep.md, fit_sweep.png")
