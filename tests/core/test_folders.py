"""Outputs are claimed, never replaced by a race: :mod:`pipeline.core.folders`."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from pipeline.core import folders
from pipeline.core.errors import InputError
from pipeline.core.folders import atomic_output_dir, atomic_output_file, rename_new

STAF = str(Path(sys.executable).with_name("staf"))


@pytest.fixture(params=["renameat2", "link-or-mkdir"])
def claim_mode(request, monkeypatch):
    """Both ways a claim is made: the kernel's no-replace rename, and the link / mkdir
    fallback of file systems without it (NFS)."""
    if request.param == "renameat2":
        if folders._renameat2 is None:
            pytest.skip("this C library has no renameat2")
    else:
        monkeypatch.setattr(folders, "_renameat2", None)
    return request.param


def test_a_claim_takes_a_free_name_and_refuses_a_taken_one(tmp_path, claim_mode):
    src, dst = tmp_path / "new.txt", tmp_path / "out.txt"
    src.write_text("new")
    rename_new(src, dst)
    assert dst.read_text() == "new" and not src.exists()
    src.write_text("newer")
    with pytest.raises(FileExistsError):
        rename_new(src, dst)
    assert dst.read_text() == "new" and src.read_text() == "newer"

    folder, taken = tmp_path / "staging", tmp_path / "result"
    folder.mkdir()
    (folder / "a").write_text("1")
    taken.mkdir()
    (taken / "b").write_text("earlier")
    with pytest.raises(FileExistsError):
        rename_new(folder, taken)
    assert sorted(p.name for p in taken.iterdir()) == ["b"] and (folder / "a").is_file()
    taken.rename(tmp_path / "aside")
    rename_new(folder, taken)
    assert sorted(p.name for p in taken.iterdir()) == ["a"] and not folder.exists()


def test_an_output_made_while_a_run_wrote_its_own_is_kept_and_the_run_fails(tmp_path,
                                                                          claim_mode):
    out = tmp_path / "out"
    with pytest.raises(InputError, match=r"out: appeared while this run wrote it .*"
                                         r"pass --overwrite"):
        with atomic_output_dir(out) as staging:
            (staging / "mine").write_text("late")
            out.mkdir()
            (out / "theirs").write_text("first")  # another run committed meanwhile
    assert [p.name for p in out.iterdir()] == ["theirs"]
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no staging left behind

    file = tmp_path / "report.json"
    with pytest.raises(InputError, match=r"report\.json: appeared while this run wrote it"):
        with atomic_output_file(file) as tmp:
            tmp.write_text("late")
            file.write_text("first")
    assert file.read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "report.json"]

    # An empty folder the user made for the output is no one's output: it gives way.
    empty = tmp_path / "empty"
    empty.mkdir()
    with atomic_output_dir(empty) as staging:
        (staging / "a").write_text("1")
    assert [p.name for p in empty.iterdir()] == ["a"]
    with atomic_output_dir(empty, overwrite=True) as staging:  # --overwrite: replaced
        (staging / "b").write_text("2")
    assert [p.name for p in empty.iterdir()] == ["b"]


def test_a_folder_claim_that_gives_way_to_another_commit_is_refused(tmp_path, monkeypatch):
    """Without renameat2 a folder is committed as mkdir (the claim), then a rename onto
    it. An empty folder at an output gives way to a commit (``swap_in``: a user's), so a
    racer may take the name while the claim is empty (seen in CI): the rename then
    meets a full folder, and the loser is refused as a claim on a taken name is, its
    staging and the winner's output left alone."""
    monkeypatch.setattr(folders, "_renameat2", None)
    staging, out = tmp_path / ".out.staging", tmp_path / "out"
    staging.mkdir()
    (staging / "who").write_text("loser")
    rename = os.rename

    def raced(src, dst):  # the other run's commit lands between our mkdir and rename
        Path(os.fsdecode(dst)).rmdir()
        winner = tmp_path / ".out.staging-winner"
        winner.mkdir()
        (winner / "who").write_text("winner")
        rename(winner, dst)
        rename(src, dst)

    monkeypatch.setattr(folders.os, "rename", raced)
    with pytest.raises(FileExistsError):
        rename_new(staging, out)
    assert (out / "who").read_text() == "winner" and (staging / "who").read_text() == "loser"


RACER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from pipeline.core import folders
    if sys.argv[3] == "link-or-mkdir":
        folders._renameat2 = None
    out, go = Path(sys.argv[1]), Path(sys.argv[2])
    try:
        with folders.atomic_output_dir(out) as staging:
            (staging / "who").write_text(sys.argv[4])
            while not go.exists():  # every racer past its output check, then all commit
                time.sleep(0.001)
    except folders.InputError as exc:
        print(exc)
        sys.exit(1)
""")


def test_of_racers_committing_one_output_at_once_exactly_one_wins(tmp_path, claim_mode):
    """Eight processes past their output check, released together at the commit (a
    delay at the commit point): one result, whole, and seven one-line refusals; three
    rounds."""
    for round_ in range(3):
        out, go = tmp_path / f"out{round_}", tmp_path / f"go{round_}"
        procs = [subprocess.Popen([sys.executable, "-c", RACER, str(out), str(go), claim_mode,
                                   str(i)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True) for i in range(8)]
        while len(list(tmp_path.glob(f".out{round_}.staging-*"))) < 8:
            assert all(p.poll() is None for p in procs), [p.communicate() for p in procs]
        go.touch()
        results = [(p.wait(timeout=60), *p.communicate()) for p in procs]
        winners = [i for i, (code, _, _) in enumerate(results) if code == 0]
        assert len(winners) == 1, results
        assert (out / "who").read_text() == str(winners[0])
        for code, stdout, stderr in results:
            assert code in (0, 1) and not stderr, stderr
            if code:
                assert "appeared while this run wrote it" in stdout
        assert not list(tmp_path.glob(f".out{round_}.staging-*"))


def test_dead_runs_temporary_files_are_swept_by_the_next_write_there(tmp_path, dead_pid):
    dead = dead_pid
    host = os.uname().nodename
    stale = tmp_path / f".leaf_v001.tmp-{host}-{dead}-1a2b3c4d.usdz"
    live = tmp_path / f".leaf_v001.tmp-{host}-{os.getpid()}-5e6f7a8b.usdz"
    other = tmp_path / f".leaf_v002.tmp-{host}-{dead}-9c0d1e2f.usdz"  # another output's
    staged = tmp_path / f".frames.staging-{host}-{dead}-k2j4x9a1"  # and a folder's
    away = tmp_path / f".leaf_v003.tmp-farm-node-7-{dead}-3b4c5d6e.usdz"  # another host's
    for file in (stale, live, other, away):
        file.write_bytes(b"half a package")
    staged.mkdir()
    with atomic_output_file(tmp_path / "leaf_v001.usdz") as tmp:
        assert tmp.name.startswith(f".leaf_v001.tmp-{host}-{os.getpid()}-")
        tmp.write_bytes(b"whole")
    # The next write in the folder sweeps every dead run's working file of this host.
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [live.name, away.name, "leaf_v001.usdz"])


def test_two_synths_into_one_new_folder_at_once_leave_one_result_and_one_refusal(tmp_path):
    out = tmp_path / "tsv"
    procs = [subprocess.Popen([STAF, "synth", "--process", "drying", "--size", "128",
                               "--frames", "30", "--seed", str(seed), "--out", str(out)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for seed in range(3)]
    results = [(p.wait(timeout=300), *p.communicate()) for p in procs]
    codes = sorted(code for code, _, _ in results)
    # Usually one wins at the commit and the others are refused there; a run that starts
    # after the winner committed is refused at its output check. Never two exit 0.
    assert codes.count(0) == 1 and set(codes) <= {0, 1}, results
    for code, _, stderr in results:
        if code:
            assert len(stderr.strip().splitlines()) == 1 and "tsv:" in stderr, stderr
    from pipeline.core.tsv import TsvBrdf

    assert TsvBrdf.read(out).shape == (128, 128)
