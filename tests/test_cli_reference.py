"""docs/commands.md is what the parsers say (issue 38: a reference that cannot rot)."""

from pipeline.cli import build_parser
from pipeline.cli.reference import PAGE, command_reference, subcommands


def test_the_command_reference_is_current():
    assert PAGE.read_text() == command_reference(), (
        f"{PAGE} is out of date: run .venv/bin/python -m pipeline.cli.reference")


def test_the_reference_has_every_command_and_group():
    names = {" ".join(words) for words, _ in subcommands(build_parser())}
    assert {"demo", "fit", "fit staf", "fit brdf", "render", "publish", "trim", "view",
            "edit normalize", "edit synthesize", "import cave", "bench fit"} <= names
    text = PAGE.read_text()
    for name in names:
        assert f"\n## staf {name}\n" in text and f"usage: staf {name}" in text
