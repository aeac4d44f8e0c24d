"""The validation step of a publish: what blocks a version before it is integrated.

Every ``pxr.UsdValidation`` validator usd-core registers runs on the staged
entry layer, composed. One is answered differently: usd-core's Sdr knows no
MaterialX nodedefs, so ``MissingShaderIdInRegistry`` would flag every
MaterialX shader; instead each shader id must be known to Sdr (the
UsdPreviewSurface fallback's shaders) or be a nodedef of the MaterialX
standard libraries or of the project's library (``mtlx/``), checked against
the loaded documents themselves. Every variant of every variant set (the
material's ``stafNetwork``: ``portable`` and ``library``) is checked, one at a
time, as a shot that selects it would compose it.
"""

from __future__ import annotations

import os
from pathlib import Path

#: The validator whose question this step answers itself (see the module docstring).
ANSWERED_HERE = "MissingShaderIdInRegistry"


def validation_problems(entry: str | os.PathLike) -> list[str]:
    """What stops the layer at ``entry`` from being published: one line per problem
    (``validator: message``, after the variant it is in), empty when it validates."""
    from pxr import Usd

    from ..core.usd_stage import open_stage

    stage = open_stage(Path(entry))
    problems = _stage_problems(stage)
    for prim in [p for p in stage.Traverse() if p.HasVariantSets()]:
        sets = prim.GetVariantSets()
        for name in sets.GetNames():
            chosen = sets.GetVariantSet(name)
            selected = chosen.GetVariantSelection()
            for variant in chosen.GetVariantNames():
                if variant == selected:
                    continue
                with Usd.EditContext(stage, stage.GetSessionLayer()):
                    chosen.SetVariantSelection(variant)
                    problems += [f"{prim.GetPath()}{{{name}={variant}}} {problem}"
                                 for problem in _stage_problems(stage)]
                    chosen.SetVariantSelection(selected)
    return problems


def _stage_problems(stage) -> list[str]:
    from pxr import Sdr, UsdShade, UsdValidation

    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    problems = [f"{e.GetName() or e.GetValidator().GetMetadata().name}: {e.GetMessage()}"
                for e in UsdValidation.ValidationContext(validators).Validate(stage)
                if e.GetName() != ANSWERED_HERE]
    library = shader_library()
    ids = sorted({UsdShade.Shader(p).GetIdAttr().Get() or "" for p in stage.Traverse()
                  if p.IsA(UsdShade.Shader)})
    registry = Sdr.Registry()
    problems += [f"shader id {i!r}: no MaterialX nodedef (standard libraries, mtlx/) and "
                 "unknown to Sdr" for i in ids
                 if library.getNodeDef(i) is None and not registry.GetShaderNodeByIdentifier(i)]
    return problems


def shader_library():
    """The MaterialX documents shader ids are checked against: the standard libraries
    and the project's (what the installed package carries)."""
    from ..core.shading.materialx import staf_library

    return staf_library()
