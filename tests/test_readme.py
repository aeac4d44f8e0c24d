"""The README as a newcomer uses it: every command it shows runs as written.

The walkthrough runs in a copy of the checkout (its files as they are, the set-up's
``.venv`` linked in), from ``make demo`` to packaging, and what each step made is
checked: the shot in ``docs/examples/`` renders over its own frames in Storm and in
Mitsuba alike, the lookdev server answers, the trimmed stream and its package verify.
``make test`` is the one command not run here: it is what runs this test (``.ci/run``).
"""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import urllib.request
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
SHOT = ROOT / "docs" / "examples" / "shot.usda"
#: The README is the front door; the rest is in docs/.
MAX_LINES = 250


def _blocks(language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```$", README.read_text(), re.M | re.S)


def _commands() -> list[str]:
    """Every command of the README's ``sh`` blocks, in order (one a line)."""
    return [line.strip() for block in _blocks("sh") for line in block.splitlines()
            if line.strip() and not line.lstrip().startswith("#")]


def test_the_readme_is_a_front_door_not_a_manual():
    lines = README.read_text().splitlines()
    assert len(lines) <= MAX_LINES, f"README.md has {len(lines)} lines (at most {MAX_LINES})"
    assert _commands()[:2] == ["make demo     # creates .venv, installs everything, runs the "
                               "whole pipeline on a simulated sample",
                               "make test     # the same set-up, then ruff and the whole "
                               "test suite"]


def test_every_page_and_file_the_readme_links_exists():
    links = re.findall(r"\]\(([^)#]+)\)", README.read_text())
    assert links
    missing = [link for link in links if not (ROOT / link).exists()]
    assert not missing, f"README.md links to missing files: {missing}"


def test_the_shot_excerpts_are_the_example_shot_verbatim():
    shot = SHOT.read_text()
    excerpts = _blocks("usda")
    assert excerpts
    for excerpt in excerpts:
        assert excerpt in shot, f"README.md shows a shot excerpt not in {SHOT}:\n{excerpt}"


def test_make_test_is_what_ci_runs():
    assert re.search(r"^make test$", (ROOT / ".ci" / "run").read_text(), re.M)
    assert re.search(r"^test: ", (ROOT / "Makefile").read_text(), re.M)


def _checkout_copy(dest: Path) -> Path:
    """The checkout's files as they are now (tracked, and untracked ones git does not
    ignore), modification times kept so that make sees the set-up as current; the
    set-up's ``.venv`` linked in."""
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others",
                             "--exclude-standard"], cwd=ROOT, capture_output=True,
                            check=True).stdout.decode().split("\0")
    for name in listed:
        source = ROOT / name
        if name and source.is_file():  # a file deleted in the working tree is gone
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, dest / name)
    (dest / ".venv").symlink_to(ROOT / ".venv")
    return dest


def _run(command: str, cwd: Path) -> str:
    done = subprocess.run(["bash", "-c", command], cwd=cwd, capture_output=True, text=True,
                          timeout=900)
    assert done.returncode == 0, f"{command!r} exited {done.returncode}:\n{done.stderr[-3000:]}"
    return done.stdout


def _view(command: str, cwd: Path) -> str:
    """Start the lookdev server as the README says, read the page from the address it
    prints, then stop it with Ctrl-C (SIGINT) as the README says."""
    server = subprocess.Popen(["bash", "-c", f"exec {command}"], cwd=cwd, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        line = server.stdout.readline()
        address = re.search(r"at (http://\S+)", line)
        assert address, f"{command!r} printed {line!r}"
        with urllib.request.urlopen(address.group(1), timeout=30) as page:
            html = page.read().decode()
        server.send_signal(signal.SIGINT)
        assert server.wait(timeout=30) == 130
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()
    assert "STAF lookdev" in html
    return address.group(1)


def _frames(folder: Path) -> np.ndarray:
    import OpenImageIO as oiio

    report = json.loads((folder / "render.json").read_text())
    return np.stack([oiio.ImageBuf(str(folder / f["file"])).get_pixels(oiio.FLOAT)[..., :3]
                     for f in report["frames"]]), report


def test_the_walkthrough_runs_as_written(tmp_path):
    copy = _checkout_copy(tmp_path / "checkout")
    stale = subprocess.run(["make", "-q", ".venv/.installed"], cwd=copy)
    if stale.returncode:
        pytest.fail("the set-up is older than pyproject.toml or the kernels' sources: "
                    "run `make setup` first")
    outputs = {}
    for command in _commands():
        if command.startswith("make test"):
            continue  # this suite itself
        if " view " in command:
            outputs[command] = _view(command, copy)
        else:
            outputs[command] = _run(command, copy)

    assets = copy / "build" / "assets" / "drying"
    assert (assets / "v001" / "drying.usda").is_file()
    assert (copy / "build" / "demo" / "render" / "contact_sheet.png").is_file()

    # The hand-written shot over its own frames 1-5, time 0 -> 1, in both renderers.
    storm, storm_report = _frames(copy / "build" / "shot" / "storm")
    mitsuba, _ = _frames(copy / "build" / "shot" / "mitsuba")
    times = [next(iter(f["staf_time"].values())) for f in storm_report["frames"]]
    assert [f["time_code"] for f in storm_report["frames"]] == [1, 2, 3, 4, 5]
    assert times == pytest.approx([0, 0.25, 0.5, 0.75, 1])
    assert storm_report["network"] == "library" and not storm_report.get("warnings")
    assert storm.shape == mitsuba.shape == (5, 320, 480, 3)
    board = mitsuba.mean(-1) > 1e-3
    assert 0.3 < board.mean() < 0.9
    # Storm's half-float maps and Mitsuba's 64 spp of one delta light on a flat board
    # agree to a fraction of a percent; only pixels on the board's edge differ more.
    ratio = storm.sum(-1)[board].sum() / mitsuba.sum(-1)[board].sum()
    assert ratio == pytest.approx(1, abs=0.01)
    relative = np.abs(storm - mitsuba).mean(-1)[board] / mitsuba.mean(-1)[board]
    assert np.percentile(relative, 95) < 0.02
    # The material changes with the shot's time: the wood dries lighter.
    brightness = [frame.mean(-1)[mask].mean() for frame, mask in zip(storm, board, strict=True)]
    assert brightness[-1] > 1.05 * brightness[0]

    trimmed = assets / "shots" / "shot"
    assert (trimmed / "v001" / "drying.usda").is_file()
    assert (trimmed / "packages" / "drying_v001.usdz").is_file()
    assert "intact" in outputs[".venv/bin/staf verify build/assets/drying"]
    assert outputs[".venv/bin/staf --help"].startswith("usage: staf")
    env = outputs[".venv/bin/staf env"]
    assert "PXR_PLUGINPATH_NAME" in env and "PXR_MTLX_PLUGIN_SEARCH_PATHS" in env
