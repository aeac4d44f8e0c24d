"""The ``staf`` commands of the shared data types: ``import cave``, ``synth``, ``env``.

One function per command, called by :mod:`pipeline.cli.data` with the parsed
arguments; each does the whole job and returns the
:class:`~pipeline.core.outcome.Outcome` the command line shows. Light to import: the
readers and the simulator (numpy, OpenEXR) load inside.
"""

from __future__ import annotations

import os

from .errors import StafError
from .outcome import Outcome


def import_cave_command(src: str | os.PathLike, out: str | os.PathLike, *,
                        model_out: str | os.PathLike | None = None,
                        overwrite: bool = False) -> Outcome:
    """``staf import cave``: a Columbia STAF database sample
    (:func:`pipeline.core.cave.read_cave_sample`) as the TSV-BRDF folder ``out`` and,
    with ``model_out``, its ``SIM/`` STAF model.

    Raises
    ------
    StafError
        ``model_out`` for a sample without ``SIM/`` (the TSV-BRDF folder is written).
    """
    from .cave import read_cave_sample

    sample = read_cave_sample(src)
    sample.tsv.write(out, overwrite=overwrite)
    result = {"sample": sample.name, "tsv": str(out), "frames": sample.tsv.n_frames,
              "height": sample.tsv.shape[0], "width": sample.tsv.shape[1]}
    if model_out:
        if sample.model is None:
            raise StafError(f"{src}: no SIM/ folder, so there is no STAF model to import")
        sample.model.write(model_out, overwrite=overwrite)
        result["model"] = str(model_out)
    return Outcome(result, f"imported {sample.name}: {sample.tsv.n_frames} frames "
                           f"{sample.tsv.shape[1]}x{sample.tsv.shape[0]} -> {out}"
                           + (f", model -> {model_out}" if model_out else ""))


def synth_command(out: str | os.PathLike, *, process: str = "drying", size: int = 64,
                  frames: int = 30, noise: float = 0.01, seed: int = 0,
                  truth_out: str | os.PathLike | None = None,
                  overwrite: bool = False) -> Outcome:
    """``staf synth``: a synthetic ``size`` x ``size`` TSV-BRDF sample of ``process``
    over ``frames`` frames (:func:`pipeline.core.synthetic.write_synthetic_tsv`), and
    with ``truth_out`` its ground-truth STAF model."""
    from .synthetic import write_synthetic_tsv

    # Frame by frame: a 2048x2048 sample's stack need not fit in memory.
    truth = write_synthetic_tsv(out, process, (size, size), frames, noise=noise, seed=seed,
                                overwrite=overwrite)
    if truth_out:
        truth.write(truth_out, overwrite=overwrite)
    return Outcome({"tsv": str(out), "truth": str(truth_out) if truth_out else None,
                    "process": process, "height": size, "width": size, "frames": frames,
                    "noise": noise, "seed": seed}, str(out))


def env_command() -> Outcome:
    """``staf env``: the environment other tools need (the USD plugin, the MaterialX
    library: :func:`pipeline.core.shading.schema.environment`) as shell exports."""
    from .shading.schema import environment

    env = environment()
    return Outcome(env, "\n".join(f"export {name}={value}" for name, value in env.items()))
