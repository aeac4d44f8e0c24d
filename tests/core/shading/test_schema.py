"""The codeless StafTimeVaryingMaterialAPI schema."""

import pytest

import pipeline.publish  # noqa: F401  (registers the schema plugin)
from pipeline.core.shading.schema import (
    API_NAME,
    CURVE_SET_API,
    GENERATED,
    SCHEMA_DIR,
    environment,
    generate,
)


def test_generated_files_are_current(tmp_path):
    for path in generate(tmp_path):
        committed = SCHEMA_DIR / path.name
        assert committed.read_text() == path.read_text(), (
            f"{committed} is stale: run python -m pipeline.core.shading.schema")
    assert {p.name for p in tmp_path.iterdir()} == set(GENERATED)


def test_api_applies_to_materials_only_and_every_property_is_documented():
    from pxr import Usd, UsdShade

    stage = Usd.Stage.CreateInMemory()
    material = UsdShade.Material.Define(stage, "/M")
    shader = UsdShade.Shader.Define(stage, "/S")
    ok, why = shader.GetPrim().CanApplyAPI(API_NAME)
    assert not ok and "Material" in why
    assert material.GetPrim().ApplyAPI(API_NAME)
    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(API_NAME)
    names = definition.GetPropertyNames()
    assert len(names) >= 30
    for name in names:
        assert definition.GetPropertyDefinition(name).GetDocumentation().strip(), name
        assert name.startswith(("staf:", "inputs:staf:")), name  # namespaced
    for group in ("Kd", "Ks", "sigma"):
        for prop in ("A", "D", "R", "O", "phiTexture", "phiSamples", "jMin", "jMax"):
            assert f"staf:{group}:{prop}" in names
    time = material.GetInput("staf:time")  # a Material interface input
    assert time
    assert time.Get() == pytest.approx(0.0)  # the schema's fallback
    time.Set(0.25, 1001.0)
    time.Set(0.75, 1010.0)
    assert time.Get(1005.5) == pytest.approx(0.5)  # time-sampled, interpolated


def test_the_curve_set_api_is_multiple_apply_documented_and_namespaced():
    from pxr import Usd, UsdShade

    stage = Usd.Stage.CreateInMemory()
    material = UsdShade.Material.Define(stage, "/M")
    prim = material.GetPrim()
    assert Usd.SchemaRegistry().IsMultipleApplyAPISchema(CURVE_SET_API)
    assert not UsdShade.Shader.Define(stage, "/S").GetPrim().CanApplyAPI(CURVE_SET_API, "set1")[0]
    assert prim.ApplyAPI(API_NAME)
    assert prim.ApplyAPI(CURVE_SET_API, "set1") and prim.ApplyAPI(CURVE_SET_API, "set2")
    for instance in ("set1", "set2"):
        for group, kind in (("Kd", "float3"), ("Ks", "float"), ("sigma", "float")):
            for prop, typ in (("phiTexture", "asset"), ("phiSamples", kind + "[]"),
                              ("jMin", kind), ("jMax", kind)):
                name = f"staf:curveSet:{instance}:{group}:{prop}"
                attr = prim.GetAttribute(name)
                assert attr and not attr.IsCustom(), name
                assert str(attr.GetTypeName()) == typ, name
                assert prim.GetPrimDefinition().GetPropertyDefinition(name) \
                    .GetDocumentation().strip(), name


def test_a_material_with_the_api_validates(component_stage):
    from pxr import UsdValidation

    stage, material = component_stage()
    material.GetPrim().ApplyAPI(API_NAME)
    material.GetPrim().ApplyAPI(CURVE_SET_API, "set1")
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    assert not errors, [e.GetMessage() for e in errors]


def test_environment_names_the_plugin_and_the_materialx_library():
    env = environment()
    assert str(SCHEMA_DIR) in env["PXR_PLUGINPATH_NAME"].split(":")
    assert env["PXR_MTLX_PLUGIN_SEARCH_PATHS"].split(":")[0].endswith("mtlx")
