"""`staf demo --gallery`'s applications: each edited, published and rendered."""

import json

from pipeline.core.synthetic import make_truth


def test_gallery_renders_every_application(tmp_path):
    import mitsuba  # noqa: F401  (required: a missing one is a failure)
    from PIL import Image

    from pipeline.gallery import run_gallery

    make_truth("drying", (16, 16), seed=1).write(tmp_path / "model")
    summary = run_gallery(tmp_path / "model", tmp_path / "gallery", times=(0.0, 1.0),
                          resolution=(32, 20), spp=2)
    names = ["original", "normalize", "extrapolate", "control_footprints",
             "control_heat_source", "transfer", "synthesize", "two_processes_1_curve",
             "two_processes_2_curves"]
    assert list(summary["applications"]) == names
    for name in names:
        assert (tmp_path / "gallery" / name / "animation.gif").is_file()
    errors = summary["applications"]["two_processes_2_curves"]["rms_error_over_noise"]
    # The pair of tests/fit/test_multi.py: since phi's end slopes are pulled flat (issue
    # 36) the single set fits it 0.86 of the noise (was 1.07), the two sets 0.49.
    assert errors["2 curves"] < 0.65 * errors["1 curve"]
    with Image.open(tmp_path / "gallery" / "gallery.png") as sheet:
        assert sheet.size[1] > 9 * 20
    assert json.loads((tmp_path / "gallery" / "gallery.json").read_text())["spp"] == 2
