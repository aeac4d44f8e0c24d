"""The ``staf`` command line. It parses arguments and calls stage APIs; no logic lives here.

Exit status: 0 on success, 1 with a one-line reason on stderr for a user
error (bad input, impossible fit, a file that cannot be read or written), 2
for bad usage, 130 (SIGINT) or 143 (SIGTERM) when interrupted before anything
was changed; an interrupted run that had already committed an output names it and still exits
130 or 143, and one whose last commit the signal waited for finishes and exits 0.
``staf --debug`` adds the traceback to any error.

One module per command group, each the arguments of its commands and, per command,
the call of one stage function (which returns the
:class:`~pipeline.core.outcome.Outcome` :func:`~pipeline.cli.common.show` prints):

``fit``
    ``fit staf``, ``fit brdf``, ``bench fit`` (:mod:`pipeline.fit.commands`).
``capture``
    ``capture``, ``calibrate`` (:mod:`pipeline.capture.commands`).
``render``
    ``render``, ``view``, ``scatter``, ``eval`` (:mod:`pipeline.render.commands`).
``publish``
    ``publish``, ``trim``, ``verify``, ``package`` (:mod:`pipeline.publish.commands`).
``edit``
    ``edit EDIT`` (:mod:`pipeline.edit.commands`).
``data``
    ``import cave``, ``synth`` (:mod:`pipeline.core.commands`).
``misc``
    ``env`` (:mod:`pipeline.core.commands`), ``compile-kernels`` (two stages'
    kernels), ``demo`` (:func:`pipeline.demo.demo_command`).
``common``
    The parser class, the argument types and shared options, :func:`show`.

This module: :func:`build_parser`, :func:`main`, and what every command shares at the
end: the one-line errors and the exit status of an interrupted run. The stages'
modules that import numpy, OpenUSD and the rest load when a command runs: ``staf
--help`` waits for none of them.
"""

from __future__ import annotations

import argparse
import re
import signal
import sys
from pathlib import Path

from ..core import interrupts
from ..core.errors import StafError
from .common import Parser

#: What ``staf --help`` says the tool is.
DESCRIPTION = """\
Time-varying materials after Gu et al. 2006: capture a sample in the dome, fit its
space-time appearance factorization (STAF), publish it as a USD asset, render and
edit it. Start with `staf demo`; each command's options are in its --help."""
#: The exit statuses, as ``staf --help`` lists them.
EXIT_STATUS = """exit status:
  0    success
  1    bad input, an impossible fit, a file that cannot be read or written
       (one line on stderr naming the file, pixel, frame or option)
  2    bad usage (one line on stderr)
  130  interrupted (SIGINT) or 143 (SIGTERM); nothing was changed, or the line
       names what was kept"""


def build_parser() -> Parser:
    """The whole ``staf`` parser: every command's arguments, and the function it runs
    (``args.func``)."""
    from importlib.metadata import PackageNotFoundError, version

    # The command groups load here, not with this module: ``main`` has its interrupt
    # handlers in by then, so a Ctrl-C while they load ends the run as interrupted
    # (nothing changed) rather than as a traceback.
    from . import capture, data, edit, fit, misc, publish, render

    parser = Parser(prog="staf", description=DESCRIPTION, epilog=EXIT_STATUS,
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--debug", action="store_true",
                        help="on an error, show the traceback as well as the one-line reason")
    try:
        release = version("staf-pipeline")
    except PackageNotFoundError:  # run from a source tree that was never installed
        release = "unknown (not installed)"
    parser.add_argument("--version", action="version", version=f"staf {release}")
    sub = parser.add_subparsers(dest="command", required=True)
    # In the order ``staf --help`` has always listed them.
    for add in (fit.add_fit, render.add_eval, data.add_import, data.add_synth,
                misc.add_compile_kernels, fit.add_bench, capture.add_capture,
                capture.add_calibrate, render.add_render, edit.add_edit, render.add_view,
                render.add_scatter, publish.add_publish, publish.add_trim, publish.add_verify,
                publish.add_package, misc.add_env, misc.add_demo):
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``staf`` with ``argv`` (None: the command line of this process, which then
    ignores a late interrupt and exits as an interrupted run must); returns the exit
    status (the module docstring)."""
    status = _main(argv)
    if argv is None:  # the staf command: its outcome is decided, a late Ctrl-C changes nothing
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if interrupts.received() is not None:  # stopped: its outputs settled and said
            interrupts.exit_now(status)
    return status


def _main(argv: list[str] | None) -> int:
    interrupts.install()
    # Start-up (parsing, and OpenUSD's modules, whose loader swallows a Ctrl-C) changes
    # nothing: in the staf process an interrupt there
    # ends it at once; in a caller's it is held and raised after.
    with interrupts.starting() if argv is None else interrupts.held():
        args = build_parser().parse_args(argv)
        if args.command in USD_COMMANDS:
            # A module's dependencies (pxr.Sdr under UsdShade) load on its first import.
            import pxr.Sdr
            import pxr.Usd
            import pxr.UsdGeom
            import pxr.UsdLux
            import pxr.UsdRender
            import pxr.UsdShade
            import pxr.UsdUtils
            import pxr.UsdValidation  # noqa: F401
    try:
        interrupts.check()
        status = args.func(args)
    except KeyboardInterrupt:
        return _interrupted(interrupts, finished=False)
    except Exception as exc:
        if interrupts.pending() is not None and not args.debug:
            # A library turned the interrupt into an error of its own (pybind11: an
            # ImportError "initialization failed" when Ctrl-C lands in a module's init).
            return _interrupted(interrupts)
        if args.debug:
            raise
        if isinstance(exc, StafError | OSError):
            print(f"staf: error: {_one_line(exc, _output_of(args))}", file=sys.stderr)
        elif type(exc).__module__.startswith("pxr") and type(exc).__name__ == "ErrorException":
            print(f"staf: error: {_usd_reason(exc)}", file=sys.stderr)
        else:  # a bug: one line, and the way to the traceback
            print(f"staf: internal error: {type(exc).__name__}: {_one_line(exc)} (a bug; "
                  "rerun with staf --debug for the traceback)", file=sys.stderr)
        return 1
    if interrupts.pending() is not None:  # held by its last commit, or swallowed by a library
        return _interrupted(interrupts, finished=True)
    return status


#: A working name: ``.NAME.staging-*``, ``.NAME.old-*``, ``.NAME.parts``, or a temporary
#: file ``.STEM.tmp-HOST-PID-XXXXXXXX.SUFFIX`` (:func:`pipeline.core.folders.atomic_output_file`).
_WORKING_NAME = re.compile(r"^\.(?P<name>.+?)\.(?:staging-|old-|parts$|tmp-.+-\d+-[0-9a-f]{8})"
                           r"(?P<suffix>.*)$")


def _user_path(path) -> str:
    """``path`` as the user named it: a hidden working name (a staging folder, a fit's
    parts, a temporary file) is shown as the output it stands for."""
    parts = list(Path(path).parts)
    for i, part in enumerate(parts):
        if part.startswith(".staging-"):  # a publish's: the asset folder it publishes into
            return str(Path(*parts[:i])) if i else "."
        m = _WORKING_NAME.match(part)
        if m:
            suffix = m["suffix"] if "tmp" in part and m["suffix"].startswith(".") else ""
            return str(Path(*parts[:i], m["name"] + suffix))
    return str(path)


#: Commands that open USD stages (their first import of pxr is made uninterruptible).
USD_COMMANDS = frozenset({"publish", "trim", "render", "edit", "eval", "verify", "package",
                          "scatter", "demo"})


def _usd_reason(exc: Exception) -> str:
    """An OpenUSD error (``Tf.ErrorException``: "Error in 'func' at line N in file F :
    'reason'" per error) as one line: its first reason and the file it names last."""
    from ..core.usd_stage import usd_error_reasons

    reasons = usd_error_reasons(exc)
    files = re.findall(r"(/[^\s'\"]+)", " ".join(reasons))
    where = _user_path(files[-1]) + ": " if files else ""
    return f"{where}OpenUSD: {reasons[0]}"


def _output_of(args) -> str | None:
    """The output a command writes, to name when a write fails without naming its file."""
    for key in ("out", "root", "report"):
        if getattr(args, key, None):
            return str(getattr(args, key))
    return None


def _one_line(exc: BaseException, output: str | None = None) -> str:
    """An exception as the one line the user reads: an OSError names its file(s) (or the
    command's output), working names inside the text are shown as their outputs."""
    if isinstance(exc, OSError) and exc.strerror:
        files = " -> ".join(_user_path(f) for f in (exc.filename, exc.filename2)
                            if f is not None)
        if not files and output:
            files = f"writing {output}"
        text = f"{files}: {exc.strerror}" if files else exc.strerror
    else:
        text = str(exc) or type(exc).__name__
        text = re.sub(r"([^\s\"'()]*/\.[^\s\"'()]*?)([.,;:]?)(?=[\s\"'()]|$)",
                      lambda m: _user_path(m[1]) + m[2], text)
    return " ".join(text.split())


def _interrupted(interrupts, finished: bool = False) -> int:
    """Exit of an interrupted run: 0 when it ran to its end anyway (the signal waited for
    its last commit); else 130 (143 for SIGTERM), naming the outputs it had committed
    (complete, kept: a capture's units for ``--resume``) or saying it changed nothing. A
    farm that stops a job half-way must not see it succeed."""
    kept = interrupts.committed()
    sig = interrupts.pending()
    if kept:
        print(f"staf: interrupted after writing {', '.join(map(str, kept))} (complete; "
              f"kept){'' if finished else '; the rest was not done'}", file=sys.stderr)
    else:
        print(interrupts.NOTHING_CHANGED, file=sys.stderr)
    if finished and kept:
        return 0
    return interrupts.EXIT_STATUS.get(sig, 130)


if __name__ == "__main__":
    sys.exit(main())
