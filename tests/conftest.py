"""Shared fixtures: synthetic samples are deterministic, so they are cached per session."""

import functools
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.core.synthetic import synthesize


@functools.cache
def _sample(process, size, frames, noise, seed):
    return synthesize(process, (size, size), frames, noise=noise, seed=seed)


@pytest.fixture(scope="session")
def sample():
    """``sample(process, size=48, frames=30, noise=0.01, seed=0)`` -> SyntheticSample."""

    def make(process="drying", size=48, frames=30, noise=0.01, seed=0):
        return _sample(process, size, frames, noise, seed)

    return make


@pytest.fixture
def component_stage():
    """``component_stage(path=None)`` -> ``(stage, material)``: a stage (in memory, or a
    new layer at ``path``) as asset validators want it (Y up, centimetres, a component
    default prim ``/Asset``) with an empty ``UsdShade.Material`` at ``/Asset/M``."""

    def make(path=None):
        from pxr import Usd, UsdGeom, UsdShade

        stage = Usd.Stage.CreateNew(str(path)) if path else Usd.Stage.CreateInMemory()
        UsdGeom.SetStageUpAxis(stage, "Y")
        UsdGeom.SetStageMetersPerUnit(stage, 0.01)
        root = UsdGeom.Xform.Define(stage, "/Asset")
        stage.SetDefaultPrim(root.GetPrim())
        Usd.ModelAPI(root).SetKind("component")
        return stage, UsdShade.Material.Define(stage, "/Asset/M")

    return make


@pytest.fixture
def benchmark_smoke(tmp_path):
    """``benchmark_smoke(script, timeout, *args)`` -> the finished process:
    ``benchmarks/SCRIPT --smoke --out TMP ARGS`` run as a user runs it, a new process;
    exit 0 asserted (with the tail of its stderr). Its outputs are in ``tmp_path``."""

    def run(script: str, timeout: float, *args: str):
        bench = Path(__file__).resolve().parents[1] / "benchmarks" / script
        done = subprocess.run([sys.executable, str(bench), "--smoke", "--out", str(tmp_path),
                               *args], capture_output=True, text=True, timeout=timeout)
        assert done.returncode == 0, done.stderr[-3000:]
        return done

    return run


@pytest.fixture
def require_revision():
    """``require_revision(REV)`` skips, saying why, when this clone lacks ``REV`` (a
    shallow clone): the benchmarks measured against an earlier revision check it out as
    a git worktree."""

    def check(revision: str) -> None:
        root = Path(__file__).resolve().parents[1]
        found = subprocess.run(["git", "cat-file", "-e", f"{revision}^{{commit}}"],
                               cwd=root, capture_output=True)
        if found.returncode:
            pytest.skip(f"the baseline revision {revision} is not in this clone (shallow?)")

    return check


@pytest.fixture
def dead_pid() -> str:
    """The process id of a process of this host that has exited (what a SIGKILLed run
    leaves in its staging folders' and temporary files' names)."""
    return subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
