"""Helpers of the publish tests."""

import json
import os
import subprocess
import sys

import pytest

#: Run under Blender's OpenUSD: every UsdValidation validator on each layer, with each
#: variant of the material's stafNetwork selected in turn (as a shot selects them), and
#: OpenUSD's own usdchecker (UsdUtils.ComplianceChecker; usd-core 26 no longer ships it).
_SCRIPT = """
import json, sys
from pxr import Sdr, Usd, UsdValidation
from pxr.UsdUtils.complianceChecker import ComplianceChecker
assert 'bpy' in Usd.__file__, Usd.__file__
validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
out = {}
for path in sys.argv[1:]:
    stage = Usd.Stage.Open(path)
    materials = [p for p in stage.Traverse() if p.GetVariantSets().HasVariantSet('stafNetwork')]
    assert materials, path + ': no material with the stafNetwork variant set'
    for variant in ('portable', 'library'):
        for prim in materials:
            prim.GetVariantSets().SetSelection('stafNetwork', variant)
        errors = UsdValidation.ValidationContext(validators).Validate(stage)
        out[path + ':' + variant] = [e.GetName() + ': ' + e.GetMessage() for e in errors]
    checker = ComplianceChecker(arkit=False, skipVariants=False)
    checker.CheckCompliance(path)
    out[path + ':usdchecker'] = checker.GetErrors() + checker.GetFailedChecks()
known = Sdr.Registry().GetShaderNodeByIdentifierAndType('ND_staf_image_float', 'mtlx')
print(json.dumps({'errors': out, 'validators': len(validators), 'sdr': bool(known)}))
"""


@pytest.fixture
def blender_problems():
    """``blender_problems(*paths)`` -> ``{"PATH:check": [problem, ...]}`` for the checks
    that found something (``{}`` when clean), under Blender's OpenUSD (the bpy wheel's
    pxr, whose UsdMtlx lets Sdr know the project's nodedefs through ``staf env``'s
    search path); checks: ``portable``, ``library`` (every validator with that network
    selected) and ``usdchecker``."""
    from pipeline.core.shading.schema import environment
    from pipeline.render.storm import storm_pxr_path

    def check(*paths):
        env = {**os.environ, **environment(),
               "PYTHONPATH": os.pathsep.join([str(storm_pxr_path()),
                                              os.environ.get("PYTHONPATH", "")])}
        done = subprocess.run([sys.executable, "-c", _SCRIPT, *map(str, paths)], env=env,
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        result = json.loads(done.stdout.strip().splitlines()[-1])
        assert result["sdr"] and result["validators"] >= 20, result
        assert len(result["errors"]) == 3 * len(paths), result["errors"].keys()
        return {key: found for key, found in result["errors"].items() if found}

    return check


@pytest.fixture
def flip_byte():
    """``flip_byte(path)``: damage a file in place by flipping the bits of its middle
    byte (a file that still opens, whose checksum no longer matches). Published files
    are read-only: it makes the file writable first, as its owner could."""

    def flip(path):
        path.chmod(path.stat().st_mode | 0o200)
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))

    return flip
