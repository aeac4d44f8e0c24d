"""The capture stage's ``staf`` commands: ``capture`` and ``calibrate``.

One function per command, called by :mod:`pipeline.cli.capture` with the parsed
arguments; each does the whole job and returns the
:class:`~pipeline.core.outcome.Outcome` the command line shows. Light to import: the
session, the simulator and the calibration (numpy, OpenCV, numba) load inside.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..core import interrupts
from ..core.outcome import Outcome


def capture_command(out: str | os.PathLike, *, fault_rate: float = 0.0,
                    failed_lamps=(), failed_cameras=(), ideal_optics: bool = False,
                    stage_repeatability_m: float | None = None, scheduler: str | None = None,
                    workers: int | None = None, progress: bool = False,
                    **settings) -> Outcome:
    """``staf capture``: run (or resume) a time-lapse session into ``out``
    (:func:`pipeline.capture.run.run_capture`), every argument checked before a
    cluster or a device starts.

    Parameters
    ----------
    out
        The capture folder.
    fault_rate, failed_lamps, failed_cameras
        The simulated line's frame error rate (each direction), and the LEDs and
        cameras of the simulated dome that fail.
    ideal_optics
        Simulated pinhole cameras with linear sensors.
    stage_repeatability_m
        The wand stage's repeatability (default: the dome's).
    scheduler, workers
        Merge each light's exposures on this Dask cluster, or on a local one.
    progress
        Show the session's progress bar.
    **settings
        The other keywords of :func:`~pipeline.capture.run.run_capture` (``frames``,
        ``interval_s``, ``sim``, ``port``, ``resolution``, ``leds`` ...).

    Returns
    -------
    Outcome
        Units, images, faults and the line's retries; interrupted after some units
        were committed, the line that says so and the exit status of the signal
        (the units are kept, whole, for ``--resume``).
    """
    from ..core.cluster import dask_client
    from .run import check_capture, check_fault_rate, run_capture
    from .session import retry_totals, units_done
    from .sim_controller import FaultPlan

    faults = None
    rate = check_fault_rate(fault_rate)
    if rate or failed_lamps or failed_cameras:
        # The rate is the line's frame error rate, in each direction.
        faults = FaultPlan(seed=settings.get("seed", 0), damage_rx=rate, damage_tx=rate,
                           failed_lamps=frozenset(failed_lamps),
                           failed_cameras=frozenset(failed_cameras))
    if stage_repeatability_m is not None:
        settings["stage_repeatability_m"] = stage_repeatability_m
    if ideal_optics:
        from .sim_dome import Optics

        settings["optics"] = Optics.ideal()
    settings["faults"] = faults
    check_capture(out, **settings)  # before the cluster: a refusal leaves nothing
    try:
        with dask_client(scheduler, workers) as client:
            manifest = run_capture(out, **settings, progress=progress, client=client)
    except KeyboardInterrupt:
        # Units are committed one by one: what was captured is kept, whole, for --resume.
        done, planned = units_done(out)
        if not planned:
            raise
        stopped_by = interrupts.pending()
        interrupts.acknowledge()
        return Outcome(messages=(f"interrupted after {done} of {planned} units in {out} "
                                 "(complete units kept; the same command with --resume "
                                 "continues)",),
                       status=interrupts.EXIT_STATUS.get(stopped_by, 130))  # stopped, not done
    units = manifest["units"]
    summary = {"out": str(out), "units": len(units),
               "images": sum(u["images"] for u in units),
               "faults": sorted({f for u in units for f in u["faults"]}),
               **retry_totals(units)}
    lines = [f"captured {summary['units']} units ({summary['images']} images) into {out}"]
    if summary["retries"]:
        kinds = ", ".join(f"{k} {n}" for k, n in summary["retries_by_kind"].items())
        lines.append(f"  line: {summary['retries']} frames resent in {summary['exchanges']} "
                     f"exchanges ({kinds})")
    lines += [f"  fault: {fault}" for fault in summary["faults"]]
    return Outcome(summary, "\n".join(lines))


def calibrate_command(capture_dir: str | os.PathLike, *, distortion: bool = True) -> Outcome:
    """``staf calibrate``: the geometric calibration of the capture folder
    ``capture_dir`` (:func:`pipeline.capture.calibration.calibrate_capture`), written
    into it as ``calibration.json``.

    Returns
    -------
    Outcome
        The calibration report, and its cameras' and LEDs' lines.
    """
    from .calibration import calibrate_capture

    report = calibrate_capture(capture_dir, distortion=distortion).report
    cams = report["cameras"]
    if isinstance(cams, dict):
        lines = [f"cameras: RMS reprojection {cams['rms_reprojection_px']:.3f} px over "
                 f"{sum(cams['observations'])} wand observations, {cams['outliers']} "
                 "outliers"]
    else:
        lines = [f"cameras: {cams}"]
    leds = report["leds"]
    if isinstance(leds, dict):
        lines.append(f"LEDs: {leds['located']} of {leds['of']} located, worst ray RMS "
                     f"{leds['max_ray_rms_mm']:.3f} mm")
    else:
        lines.append(f"LEDs: {leds}")
    lines.append(f"wrote {Path(capture_dir) / 'calibration.json'}")
    return Outcome(report, "\n".join(lines))
