"""The codeless ``StafTimeVaryingMaterialAPI`` schema: generation and registration.

``usd_schemas/schema.usda`` is the source. :func:`generate` runs usd-core's
``usdGenSchema`` on it and makes the generated ``plugInfo.json`` loadable as
a resource-only plugin (no library, resource path and root "."), as
DESIGN.md section 5 describes; the generated files are committed and a test
checks they are current (``python -m pipeline.core.shading.schema`` rewrites them).
:func:`register` registers the plugin before USD's schema registry is first
used; :func:`environment` gives the variables other tools need to find it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from ..errors import StafError
from ..resources import resource_dir

SCHEMA_DIR = resource_dir("usd_schemas")
SCHEMA_SOURCE = SCHEMA_DIR / "schema.usda"
API_NAME = "StafTimeVaryingMaterialAPI"
#: The multiple-apply schema of a material's extra curve sets (instances ``set1`` ...).
CURVE_SET_API = "StafCurveSetAPI"
GENERATED = ("generatedSchema.usda", "plugInfo.json")

_registered = False


def generate(out_dir: str | os.PathLike) -> list[Path]:
    """Run usdGenSchema on ``schema.usda`` into ``out_dir``; the files written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        done = subprocess.run([sys.executable, "-m", "pxr.Usd.usdGenSchema", str(SCHEMA_SOURCE),
                               tmp], capture_output=True, text=True)
        if done.returncode != 0:
            raise StafError(f"usdGenSchema failed: {done.stderr.strip().splitlines()[-1:]}")
        info_path = Path(tmp) / "plugInfo.json"
        lines = [ln for ln in info_path.read_text().splitlines() if not ln.startswith("#")]
        info = json.loads("\n".join(lines))
        for plugin in info["Plugins"]:
            plugin.pop("LibraryPath", None)
            plugin["ResourcePath"] = "."
            plugin["Root"] = "."
        info_path.write_text(json.dumps(info, indent=4, sort_keys=True) + "\n")
        _document_multiple_apply(Path(tmp) / "generatedSchema.usda")
        written = []
        for name in GENERATED:
            shutil.copyfile(Path(tmp) / name, out_dir / name)
            written.append(out_dir / name)
    return written


def _document_multiple_apply(generated: Path) -> None:
    """Give the properties of multiple-apply schemas their documentation.

    usdGenSchema looks a template property's doc up by its last name component
    only, so ``staf:curveSet:__INSTANCE_NAME__:Kd:jMax`` (base name ``Kd:jMax``)
    arrives without one. The brief doc is taken from the source as usdGenSchema
    does for every other property.
    """
    from pxr import Sdf, Usd

    source = Sdf.Layer.FindOrOpen(str(SCHEMA_SOURCE))
    layer = Sdf.Layer.FindOrOpen(str(generated))
    for cls in layer.rootPrims:
        for prop in cls.properties:
            if not Usd.SchemaRegistry.IsMultipleApplyNameTemplate(prop.name) or \
                    "userDocBrief" in prop.customData:
                continue
            base = Usd.SchemaRegistry.GetMultipleApplyNameTemplateBaseName(prop.name)
            spec = source.GetPropertyAtPath(cls.path.AppendProperty(base))
            if spec is not None and spec.documentation:
                prop.customData = {**prop.customData,
                                   "userDocBrief": " ".join(spec.documentation.split())}
    layer.Save()


def register() -> None:
    """Register the schema plugin with USD (idempotent; call before using the schema)."""
    global _registered
    if _registered:
        return
    try:
        from pxr import Plug
    except ImportError:  # pragma: no cover - a dependency of the project
        raise StafError("usd-core is not installed (pip install usd-core)") from None
    Plug.Registry().RegisterPlugins(str(SCHEMA_DIR))
    _registered = True


def environment() -> dict[str, str]:
    """Environment variables that let other tools and renderers find the project's
    USD schema plugin and MaterialX library."""
    from .paths import LIBRARY_DIR

    def joined(name, path):
        current = os.environ.get(name, "")
        parts = [p for p in current.split(os.pathsep) if p]
        return os.pathsep.join([str(path)] + [p for p in parts if p != str(path)])

    return {"PXR_PLUGINPATH_NAME": joined("PXR_PLUGINPATH_NAME", SCHEMA_DIR),
            "PXR_MTLX_PLUGIN_SEARCH_PATHS": joined("PXR_MTLX_PLUGIN_SEARCH_PATHS", LIBRARY_DIR)}


def environment_without(env: dict[str, str]) -> dict[str, str]:
    """``env`` with the project's schema plugin and MaterialX library taken off the paths
    :func:`environment` puts them on (emptied variables removed): what another studio's
    renderer sees."""
    from .paths import LIBRARY_DIR

    env = dict(env)
    mine = {str(SCHEMA_DIR), str(LIBRARY_DIR)}
    for name in environment():
        kept = [p for p in env.get(name, "").split(os.pathsep) if p and p not in mine]
        if kept:
            env[name] = os.pathsep.join(kept)
        else:
            env.pop(name, None)
    return env


if __name__ == "__main__":
    for path in generate(SCHEMA_DIR):
        print(f"wrote {path}")
