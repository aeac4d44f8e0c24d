"""The package installs and runs anywhere (issue 18): a wheel, installed into a fresh
virtual environment outside the checkout, carries the USD schema plugin and the
MaterialX library, and publishes, verifies, evaluates and renders (Mitsuba and Storm)
from there."""

import json
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
RESOURCES = {"pipeline._resources.mtlx": "mtlx", "pipeline._resources.usd_schemas": "usd_schemas"}


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_the_wheel_lists_every_package_and_maps_the_data_folders():
    """pyproject lists the packages (find cannot see the data folders): every folder of
    ``pipeline/`` with an ``__init__.py`` is listed, and the data folders are mapped."""
    setuptools = _pyproject()["tool"]["setuptools"]
    on_disk = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "pipeline").rglob(
        "__init__.py")}
    listed = set(setuptools["packages"])
    assert {p for p in listed if not p.startswith("pipeline._resources")} == on_disk
    assert setuptools["package-dir"] == RESOURCES
    for package, folder in RESOURCES.items():
        # The data folder and each folder in it are packages (as setuptools wants them).
        carried, subpackages = set(), {package}
        for sub in [ROOT / folder, *(d for d in (ROOT / folder).rglob("*") if d.is_dir())]:
            name = ".".join([package, *sub.relative_to(ROOT / folder).parts])
            subpackages.add(name)
            carried |= {f for pattern in setuptools["package-data"].get(name, [])
                        for f in sub.glob(pattern)}
        assert subpackages <= listed, folder
        tracked = {f for f in (ROOT / folder).rglob("*") if f.is_file()
                   and "__pycache__" not in f.parts}
        assert carried == tracked, folder


def _venv_site(venv: Path) -> Path:
    return venv / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / \
        "site-packages"


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A fresh virtual environment with the wheel installed (``--no-deps``); its
    dependencies from this environment's site-packages through a ``.pth`` line, which
    adds the folder but runs none of its ``.pth`` files, so the checkout's editable
    install stays out. Returns ``(venv, work folder outside the checkout)``."""
    tmp = tmp_path_factory.mktemp("wheel")
    source = tmp / "source"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, source / name)
    for folder in ("pipeline", "mtlx", "usd_schemas"):
        shutil.copytree(ROOT / folder, source / folder,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc",
                                                      "*.so"))
    dist = tmp / "dist"
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-index",
                            "--no-build-isolation", "-q", "-w", str(dist), str(source)],
                           capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stderr
    (wheel,) = dist.glob("staf_pipeline-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    deps = Path(np.__file__).resolve().parents[1]
    (_venv_site(venv) / "staf-dependencies.pth").write_text(f"{deps}\n")
    install = subprocess.run([sys.executable, "-m", "pip", "--python", str(venv / "bin" /
                              "python"), "install", "--no-deps", "--no-index", "-q", str(wheel)],
                             capture_output=True, text=True, timeout=300)
    assert install.returncode == 0, install.stderr
    work = tmp / "work"
    work.mkdir()
    return venv, work


def _outside_env() -> dict[str, str]:
    """This environment without Python's or USD's search paths: what a farm node has."""
    return {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "PXR_"))}


def _staf(installed, *args):
    venv, work = installed
    return subprocess.run([str(venv / "bin" / "staf"), *map(str, args)], cwd=work,
                          env=_outside_env(), capture_output=True, text=True, timeout=600)


def test_the_installed_package_has_its_schema_and_library_without_a_checkout(installed):
    venv, work = installed
    site = _venv_site(venv).resolve()
    probe = subprocess.run(
        [str(venv / "bin" / "python"), "-c",
         "import json, pipeline, pipeline.publish; from pipeline.core.shading import paths,"
         " schema; from pxr import Usd; print(json.dumps([pipeline.__file__, str(paths."
         "DEFS_FILE), str(schema.SCHEMA_DIR), bool(Usd.SchemaRegistry.GetTypeFromSchemaTypeName("
         "schema.API_NAME))]))"],
        cwd=work, capture_output=True, text=True, timeout=120, env=_outside_env())
    assert probe.returncode == 0, probe.stderr
    module, defs, schema_dir, registered = json.loads(probe.stdout)
    for path in (module, defs, schema_dir):
        assert Path(path).resolve().is_relative_to(site), path
    assert Path(defs).is_file() and (Path(schema_dir) / "plugInfo.json").is_file()
    assert registered
    env = _staf(installed, "env", "--json")
    assert env.returncode == 0, env.stderr
    paths = json.loads(env.stdout)
    for name in ("PXR_PLUGINPATH_NAME", "PXR_MTLX_PLUGIN_SEARCH_PATHS"):
        assert Path(paths[name].split(os.pathsep)[0]).resolve().is_relative_to(site), name


def test_the_installed_package_publishes_verifies_evaluates_and_renders(installed):
    _, work = installed
    steps = [("synth", "--process", "rusting", "--size", "16", "--frames", "8", "--out", "tsv"),
             ("fit", "staf", "tsv", "--out", "model"),
             ("publish", "model", "--name", "farm_tile", "--root", "assets")]
    for step in steps:
        done = _staf(installed, *step)
        assert done.returncode == 0, (step, done.stderr)
    entry = work / "assets" / "farm_tile" / "v001" / "farm_tile.usda"
    assert entry.is_file()
    for step in (("verify", entry.parent),
                 ("eval", entry, "--time", "0.4", "--out", "eval.exr"),
                 ("render", entry, "--time", "0.4", "--res", "32x24", "--spp", "2", "--out",
                  "mitsuba"),
                 ("render", entry, "--time", "0.4", "--res", "32x24", "--renderer", "storm",
                  "--out", "storm"),
                 ("view", entry, "--export", "page")):
        done = _staf(installed, *step)
        assert done.returncode == 0, (step, done.stderr)
    assert (work / "eval.exr").is_file()
    # The lookdev page's own files come with the wheel.
    for name in ("index.html", "viewer.js", "viewer.css", "data/asset.json"):
        assert (work / "page" / name).is_file(), name
    for folder in ("mitsuba", "storm"):
        assert any((work / folder).glob("*.exr")), folder
