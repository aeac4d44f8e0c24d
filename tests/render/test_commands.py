"""``staf render --compare``'s table, composed by :mod:`pipeline.render.commands`."""

from pipeline.render.commands import COMPARE_LABELS, format_compare_table


def test_the_compare_table_has_a_row_per_time_and_renderer_in_its_order():
    stats = {"mean_ratio": 1.01234, "mean": 0.0123, "p95": 0.045, "over_25": 0.001}
    report = {"reference": "Mitsuba", "times": [
        {"time": 0.0, "storm": stats, "glsl": stats},
        {"time": 0.5, "exact": stats}]}
    lines = format_compare_table(report).splitlines()
    assert lines[0] == "against Mitsuba, per-pixel relative difference on the lit sphere"
    assert lines[1].split() == ["time", "renderer", "mean", "ratio", "mean", "p95", ">25%",
                                "off"]
    assert [(line[:6].strip(), line[7:41].strip()) for line in lines[2:]] == [
        ("0", COMPARE_LABELS["glsl"]), ("0", COMPARE_LABELS["storm"]),
        ("0.5", COMPARE_LABELS["exact"])]  # the labels' order, not the report's
    assert lines[2].endswith("    1.0123    1.23%    4.50%     0.10%")
