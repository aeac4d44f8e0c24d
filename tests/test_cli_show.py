"""What the command line prints of a stage's :class:`~pipeline.core.outcome.Outcome`
(:func:`pipeline.cli.common.show`), and that every command is the call of one stage
function: the parser binds each to a ``cmd_*`` of its group's module."""

import argparse

import pytest

from pipeline.cli import build_parser
from pipeline.cli.common import show
from pipeline.core.outcome import Outcome


def test_show_prints_messages_then_the_output_then_notes(capsys):
    outcome = Outcome({"out": "x", "n": 2}, "two lines\nof text", messages=("warning: w",),
                      notes=("clamped 3",), status=0)
    assert show(argparse.Namespace(json=False), outcome) == 0
    out, err = capsys.readouterr()
    assert out == "two lines\nof text\n"
    assert err == "staf: warning: w\nstaf: note: clamped 3\n"
    assert show(argparse.Namespace(json=True), outcome) == 0
    out, err = capsys.readouterr()
    assert out == '{\n  "out": "x",\n  "n": 2\n}\n'  # the notes' facts are in the summary
    assert err == "staf: warning: w\n"


def test_show_prints_each_yielded_outcome_before_the_command_goes_on(capsys):
    """A command that goes on after showing something (a served page, the demo's
    gallery) yields: each outcome is printed before the next is made, and the last
    one's status is the command's."""
    seen = []

    def command():
        yield Outcome({"url": "u"}, "first")
        seen.append(capsys.readouterr().out)  # what was printed before going on
        yield Outcome(None, None, messages=("interrupted after 1 of 2 units",), status=143)

    assert show(argparse.Namespace(json=False), command()) == 143
    assert seen == ["first\n"]
    assert capsys.readouterr().err == "staf: interrupted after 1 of 2 units\n"


def _commands(parser, path=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _commands(sub, (*path, name))
    if parser._defaults.get("func"):
        yield path, parser._defaults["func"]


def test_every_command_runs_a_function_of_its_groups_module():
    commands = dict(_commands(build_parser()))
    assert len(commands) == 23
    groups = {"fit": "fit", "bench": "fit", "capture": "capture", "calibrate": "capture",
              "render": "render", "view": "render", "scatter": "render", "eval": "render",
              "publish": "publish", "trim": "publish", "verify": "publish",
              "package": "publish", "edit": "edit", "import": "data", "synth": "data",
              "env": "misc", "compile-kernels": "misc", "demo": "misc"}
    for path, func in commands.items():
        assert func.__module__ == f"pipeline.cli.{groups[path[0]]}", path
        assert func.__name__.startswith("cmd_"), path


@pytest.mark.parametrize("argv", [["fit", "staf", "t", "--out", "m", "--parameters", "Ks,sigma"],
                                  ["edit", "normalize", "s", "--out", "o"]])
def test_the_parser_still_takes_what_it_took(argv):
    args = build_parser().parse_args(argv)
    assert args.func.__name__ in ("cmd_fit_staf", "cmd_edit")
