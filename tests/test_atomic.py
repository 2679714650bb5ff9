"""Atomic, consistent output (rolldesign.artifacts): the header and the JSON of a spec appear
together or not at all, failures and SIGKILLs leave the previous pair intact and no temporary
files, nothing under --out is followed, and nothing is written outside it.

The kill tests run the real write path in subprocesses; a seam (``artifacts._checkpoint``),
replaced only inside the test's driver script, pauses between steps and records how far a run
got, so that every kill can be judged exactly. Writes only under tmp_path."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rolldesign import artifacts
from rolldesign.artifacts import check_artifacts, clean_leftovers, write_artifacts
from rolldesign.cli import app
from rolldesign.errors import SpecError

from .helpers import ROOT, spec_text

PY = sys.executable
ENV = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
LINUX = sys.platform.startswith("linux")


# A header and a JSON of "version" v, each ending in a marker (a truncation is visible). The
# source is shared with the kill drivers, which must not import the test module (start-up time).
PAIR_SRC = textwrap.dedent("""
    import json
    def pair(v, size=100):
        return {
            "car/car.h": f"/* v{v} */\\n" + f"#define CAR_X{v} 1\\n" * size + f"/* end v{v} */\\n",
            "car/car.json": json.dumps({"v": str(v), "pad": "x" * size, "end": f"v{v}"}) + "\\n",
        }
""")
exec(PAIR_SRC)


def tree(d: Path) -> dict[str, bytes | str]:
    """Every entry under ``d``: relative path -> bytes (files), 'dir', or 'link -> target'."""
    out: dict[str, bytes | str] = {}
    for p in sorted(d.rglob("*")):
        rel = p.relative_to(d).as_posix()
        if p.is_symlink():
            out[rel] = f"link -> {os.readlink(p)}"
        elif p.is_dir():
            out[rel] = "dir"
        else:
            out[rel] = p.read_bytes()
    return out


def as_tree(files: dict[str, str]) -> dict[str, bytes | str]:
    t: dict[str, bytes | str] = {rel: text.encode() for rel, text in files.items()}
    for rel in files:
        if "/" in rel:
            t[rel.split("/")[0]] = "dir"
    return dict(sorted(t.items()))


# --------------------------------------------------------------------------- in-process behaviour
def test_write_rewrite_and_unchanged(tmp_path):
    out = tmp_path / "a" / "b"  # created with its parents
    v1 = pair(1)
    assert sorted(p.relative_to(out).as_posix() for p in write_artifacts(v1, out)) == sorted(v1)
    assert tree(out) == as_tree(v1)
    h_inode = (out / "car/car.h").stat().st_ino
    assert write_artifacts(v1, out) == []  # identical: nothing rewritten, not even the directory
    assert (out / "car/car.h").stat().st_ino == h_inode
    # Only the JSON changes: the pair is swapped in, the unchanged header keeps its inode (and mtime).
    v2 = {"car/car.h": v1["car/car.h"], "car/car.json": pair(2)["car/car.json"]}
    assert [p.name for p in write_artifacts(v2, out)] == ["car.json"]
    assert tree(out) == as_tree(v2)
    assert (out / "car/car.h").stat().st_ino == h_inode


def test_user_files_in_a_unit_survive_and_mode_is_kept(tmp_path):
    out = tmp_path / "out"
    write_artifacts(pair(1), out)
    (out / "car" / "NOTES.txt").write_text("mine\n")
    os.symlink("car.h", out / "car" / "alias.h")
    (out / "car").chmod(0o750)
    write_artifacts(pair(2), out)
    t = tree(out)
    assert t["car/NOTES.txt"] == b"mine\n" and t["car/alias.h"] == "link -> car.h"
    assert t["car/car.h"] == pair(2)["car/car.h"].encode()
    assert (out / "car").stat().st_mode & 0o777 == 0o750


def test_many_units_and_single_files(tmp_path):
    files = {**pair(1), "bus/bus.h": "h\n", "bus/bus.json": "{}\n", "README": "r\n"}
    write_artifacts(files, tmp_path)
    assert tree(tmp_path) == as_tree(files)
    files["README"] = "r2\n"
    assert [p.name for p in write_artifacts(files, tmp_path)] == ["README"]
    assert tree(tmp_path) == as_tree(files)


@pytest.mark.parametrize("rel", ["../x", "/etc/x", "a/../../x", "a/b/c", ".", "a/", "a\\b", "a/.car.new-0123456789abcdef",
                                 "x\0y"])
def test_paths_that_could_leave_out_are_refused(tmp_path, rel):
    out = tmp_path / "out"
    with pytest.raises(SpecError, match="refusing to write"):
        write_artifacts({rel: "x"}, out)
    assert tree(tmp_path) == {}  # refused before anything, even --out, is created


def test_a_file_and_a_directory_of_the_same_name_are_refused(tmp_path):
    with pytest.raises(SpecError, match="both a file and a directory"):
        write_artifacts({"car": "x", "car/car.h": "y"}, tmp_path)


def test_symlinked_unit_directory_is_refused_not_followed(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "car.h").write_text("precious\n")
    out = tmp_path / "out"
    out.mkdir()
    os.symlink(outside, out / "car")
    with pytest.raises(SpecError, match="symbolic link"):
        write_artifacts(pair(1), out)
    assert tree(outside) == {"car.h": b"precious\n"}


def test_symlinked_artifact_is_replaced_not_written_through(tmp_path):
    outside = tmp_path / "outside.h"
    outside.write_text("precious\n")
    out = tmp_path / "out"
    (out / "car").mkdir(parents=True)
    os.symlink(outside, out / "car" / "car.h")
    os.symlink(outside, out / "README")
    files = {**pair(1), "README": "r\n"}
    # check calls a symlinked artifact stale (synth will replace it), even if the target matches
    outside.write_text(files["README"])
    assert {s.rel: s.reason for s in check_artifacts(files, out)}["README"] == "not a regular file"
    write_artifacts(files, out)
    assert outside.read_text() == files["README"]  # untouched
    assert tree(out) == as_tree(files)  # regular files now
    assert check_artifacts(files, out) == []


def test_foreign_directory_in_a_unit_is_refused(tmp_path):
    write_artifacts(pair(1), tmp_path)
    (tmp_path / "car" / "sub").mkdir()
    with pytest.raises(SpecError, match="holds a directory 'sub'"):
        write_artifacts(pair(2), tmp_path)
    assert (tmp_path / "car/car.h").read_text() == pair(1)["car/car.h"]


def test_out_is_a_file_or_unit_is_a_file(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(SpecError, match="exists and is not a directory"):
        write_artifacts(pair(1), tmp_path / "f")
    (tmp_path / "o").mkdir()
    (tmp_path / "o" / "car").write_text("x")
    with pytest.raises(SpecError, match="exists and is not a directory"):
        write_artifacts(pair(1), tmp_path / "o")
    assert (tmp_path / "o" / "car").read_text() == "x"


def _flaky(monkeypatch, target, name: str, n: int):
    """Make ``target.name`` raise ENOSPC on its n-th call; returns a call counter."""
    real = getattr(target, name)
    calls = [0]

    def wrapper(*args, **kwargs):
        calls[0] += 1
        if calls[0] == n:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(*args, **kwargs)

    monkeypatch.setattr(target, name, wrapper)
    return calls


@pytest.mark.parametrize("mode", ["default", "no_tmpfile", "no_exchange"])
@pytest.mark.parametrize("syscall", ["write", "fsync", "link", "mkdir", "rename", "open", "chmod", "unlink",
                                     "_exchange"])
def test_a_failing_syscall_anywhere_leaves_a_complete_pair_and_no_temps(tmp_path, monkeypatch, syscall, mode):
    """Fail the n-th call of one syscall, for every n: either SpecError (exit 2) naming the OS
    error with the previous pair byte-identical and nothing else in the folder, or (a failure
    while removing the old pair after the swap) the new pair in place and the leftover removed
    by the next write."""
    out = tmp_path / "out"
    old, new = pair(1), pair(2, size=300)
    expect_new = {**as_tree(new), "car/NOTES.txt": b"mine\n"}
    if mode == "no_tmpfile":
        monkeypatch.setattr(artifacts, "_O_TMPFILE", 0)
    if mode == "no_exchange":
        monkeypatch.setattr(artifacts, "_exchange", lambda *a: False)
    failures = 0
    for n in range(1, 200):
        write_artifacts(old, out)
        (out / "car" / "NOTES.txt").write_text("mine\n")
        expect_old = tree(out)
        with monkeypatch.context() as m:
            calls = _flaky(m, artifacts if syscall.startswith("_") else artifacts.os, syscall, n)
            try:
                write_artifacts(new, out)
            except SpecError as exc:
                failures += 1
                assert "No space left on device" in str(exc) and exc.exit_code == 2
                assert tree(out) == expect_old, n
                continue
        reached = calls[0] >= n
        if reached:  # failed after the swap, while removing the old pair
            assert {k: v for k, v in tree(out).items() if not k.startswith(".car.")} == expect_new
            write_artifacts(new, out)
        assert tree(out) == expect_new, n
        if not reached:
            break
    else:  # pragma: no cover
        raise AssertionError("the write never completed")
    # Every one of these is on the write path (unlink only after the swap; rename only without
    # the exchange), so each mode saw at least one failure of it.
    if syscall != "unlink" and not (syscall == "rename" and mode != "no_exchange"):
        assert failures >= 1


def test_fallback_without_directory_descriptors(tmp_path, monkeypatch):
    monkeypatch.setattr(artifacts, "_DIR_FDS", False)
    write_artifacts(pair(1), tmp_path)
    write_artifacts(pair(2), tmp_path)
    assert tree(tmp_path) == as_tree(pair(2))


def test_leftovers_of_killed_runs_are_cleaned_and_old_pair_restored(tmp_path):
    out = tmp_path
    write_artifacts(pair(1), out)
    # A run killed inside the window (a staging directory), a killed single-file replace, and a
    # run of the two-rename fallback killed between its renames (no 'bus', the old pair aside).
    (out / ".car.new-0123456789abcdef").mkdir()
    (out / ".car.new-0123456789abcdef" / "car.h").write_text("half")
    (out / ".README.tmp-00000000000000ff").write_text("half")
    (out / ".bus.old-aaaaaaaaaaaaaaaa").mkdir()
    (out / ".bus.old-aaaaaaaaaaaaaaaa" / "bus.h").write_text("old bus\n")
    (out / ".bus.new-bbbbbbbbbbbbbbbb").mkdir()
    (out / ".keep.me").write_text("not ours\n")
    assert clean_leftovers(out) == [".README.tmp-00000000000000ff", ".bus.new-bbbbbbbbbbbbbbbb",
                                    ".bus.old-aaaaaaaaaaaaaaaa", ".car.new-0123456789abcdef"]
    assert tree(out) == {**as_tree(pair(1)), ".keep.me": b"not ours\n", "bus": "dir", "bus/bus.h": b"old bus\n"}
    # write_artifacts cleans first, too
    (out / ".car.new-0123456789abcdef").mkdir()
    write_artifacts(pair(2), out)
    assert ".car.new-0123456789abcdef" not in os.listdir(out)


# --------------------------------------------------------------------------- --out and the CLI
def reduced_spec(tmp_path: Path, mass: float = 1300) -> Path:
    p = tmp_path / "car.yaml"
    p.write_text(spec_text("mmst_table2", no_design=True, no_sliding=True).replace(
        "mass_kg: 1300", f"mass_kg: {mass}"))
    return p


def test_synth_out_anywhere_writes_nothing_outside(tmp_path, monkeypatch):
    spec = reduced_spec(tmp_path)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    before = tree(tmp_path)
    runner = CliRunner()
    for out in ["rel/out", "./x/../y", str(tmp_path / "abs" / "deep" / "er"), "."]:
        r = runner.invoke(app, ["synth", str(spec), "--out", out])
        assert r.exit_code == 0, r.output
        root = (work / out).resolve()
        assert tree(root)["mmst_table2/mmst_table2.h"].startswith(b"/*")
    after = tree(tmp_path)
    new = sorted(k for k in after if k not in before)
    for k in new:  # everything new lies under one of the --out directories
        assert k.split("/")[0] in ("abs", "work"), k
        assert k.startswith(("abs/deep/er", "work/rel/out", "work/y", "work/mmst_table2", "abs", "work/rel",
                             "work/x")), k
    assert not (work / "x").exists() or tree(work / "x") == {}


def test_synth_into_symlinked_unit_fails_cleanly(tmp_path):
    spec = reduced_spec(tmp_path)
    outside = tmp_path / "outside"
    outside.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    os.symlink(outside, out / "mmst_table2")
    r = CliRunner().invoke(app, ["synth", str(spec), "--out", str(out)])
    assert r.exit_code == 2 and "symbolic link" in r.output and "Traceback" not in r.output
    assert tree(outside) == {}


# --------------------------------------------------------------------------- SIGKILL
LOOP_DRIVER = PAIR_SRC + textwrap.dedent(r"""
    import os, random, sys, time
    from pathlib import Path
    import rolldesign.artifacts as a
    out, trace, seed, start = Path(sys.argv[1]), sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    rng = random.Random(seed)
    tfd = os.open(trace, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    pause_at = sys.argv[5]
    def checkpoint(event, name):
        os.write(tfd, f"{event} {name}\n".encode())
        if event == pause_at:
            time.sleep(60)
        elif event not in ("commit", "swap"):  # no pause in the named window: it is meant to be short
            time.sleep(rng.random() * 0.003)
    a._checkpoint = checkpoint
    os.write(tfd, b"ready\n")  # imported: the kills are timed from here, not from the fork
    i = start
    while True:
        i += 1
        a.write_artifacts(pair(i, size=(i * 7919) % 20000), out)
        os.write(tfd, f"done {i}\n".encode())
""")


@contextlib.contextmanager
def spawn(args: list[str], **kwargs):
    """A subprocess that is SIGKILLed when the block ends, however it ends (no orphan drivers)."""
    proc = subprocess.Popen(args, env=ENV, **kwargs)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def read_pair(out: Path) -> int:
    """The version of the pair in ``out/car``; asserts both files are complete and from one run."""
    files = {rel: (out / rel).read_text() for rel in ("car/car.h", "car/car.json")}
    v = int(json.loads(files["car/car.json"])["v"])
    assert files == pair(v, size=(v * 7919) % 20000) or files == pair(v), f"mixed or partial pair at v{v}"
    return v


def last_event(trace: Path) -> tuple[str, int]:
    lines = trace.read_text().splitlines()
    done = [int(l.split()[1]) for l in lines if l.startswith("done ")]
    return (lines[-1].split()[0] if lines else ""), (done[-1] if done else -1)


@pytest.mark.skipif(not LINUX, reason="the atomic directory exchange is Linux-specific (renameat2)")
@pytest.mark.slow
def test_sigkill_at_random_points_of_a_write_loop(tmp_path):
    """Kill a process that rewrites the pair in a loop at random instants, many times: the pair on
    disk is always complete and from one version (the last finished or the next), and nothing
    is left over, except after a kill inside the named window, where the leftover is one staging
    directory and the next run removes it."""
    out, trace = tmp_path / "out", tmp_path / "trace"
    write_artifacts(pair(0), out)
    rng = random.Random(20240607)
    version, stats = 0, {"kills": 0, "in_window": 0, "left_a_staging_dir": 0, "versions_advanced": 0,
                         "killed_before_cleanup": 0}
    previous: list[str] = []  # what the previous kill left
    iterations = 40
    for it in range(iterations):
        trace.write_text("")
        with spawn([PY, "-c", LOOP_DRIVER, str(out), str(trace), str(it), str(version), ""],
                   stderr=subprocess.PIPE) as proc:
            deadline = time.monotonic() + 60
            while not trace.read_text().startswith("ready") and time.monotonic() < deadline:
                time.sleep(0.001)
            time.sleep(rng.random() * 0.1)
            proc.send_signal(signal.SIGKILL)
            _, err = proc.communicate()
        assert proc.returncode == -signal.SIGKILL, err.decode()
        stats["kills"] += 1
        event, done = last_event(trace)
        v = read_pair(out)
        assert v in (max(done, version), max(done, version) + 1), (v, done, version)
        stats["versions_advanced"] += v > version
        leftovers = [n for n in os.listdir(out) if n != "car"]
        if event in ("commit", "swap"):
            stats["in_window"] += 1
            stats["left_a_staging_dir"] += len(leftovers)
            assert len(leftovers) <= 1 and all(n.startswith(".car.new-") for n in leftovers), leftovers
            for n in leftovers:  # garbage: the new pair being linked, or the old one being removed
                assert set(os.listdir(out / n)) <= {"car.h", "car.json"}
        elif "cleaned" not in trace.read_text():
            # Killed before its first write removed what the previous kill left (a run removes
            # leftovers when it starts writing, not when it starts): those may still be there,
            # nothing else. (Issue 11: this case was the "leftover after `ready`" failure.)
            stats["killed_before_cleanup"] += 1
            assert set(leftovers) <= set(previous), (event, leftovers, previous)
        else:
            assert leftovers == [], (event, leftovers)
        assert sorted(os.listdir(out / "car")) == ["car.h", "car.json"]
        previous = leftovers
        version = v
    write_artifacts(pair(version + 1), out)
    assert os.listdir(out) == ["car"]
    print(f"\nwrite-loop kills: {stats}")
    assert stats["versions_advanced"] >= iterations // 4  # the kills did land during writes


SYNTH_DRIVER = textwrap.dedent(r"""
    import os, random, sys, time
    import rolldesign.artifacts as a
    trace, seed = sys.argv[1], int(sys.argv[2])
    rng = random.Random(seed)
    tfd = os.open(trace, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    def checkpoint(event, name):
        os.write(tfd, f"{event} {name}\n".encode())
        if event != "swap":
            time.sleep(rng.random() * 0.02)
    a._checkpoint = checkpoint
    from rolldesign.cli import main
    sys.argv = ["rolldesign", *sys.argv[3:]]
    main()
""")


@pytest.mark.skipif(not LINUX, reason="the atomic directory exchange is Linux-specific (renameat2)")
@pytest.mark.slow
def test_sigkill_during_rolldesign_synth(tmp_path):
    """`rolldesign synth` in a subprocess, SIGKILLed after a random step of its write (or at a
    random instant): the artifacts are the previous ones or the new ones, byte for byte."""
    from rolldesign.design.compose import design
    from rolldesign.emit import emit_all
    from rolldesign.spec.loader import load_spec

    out, trace = tmp_path / "gen", tmp_path / "trace"
    spec = reduced_spec(tmp_path, mass=1300)
    assert CliRunner().invoke(app, ["synth", str(spec), "--out", str(out)]).exit_code == 0
    old = tree(out)
    spec = reduced_spec(tmp_path, mass=1350)
    ls = load_spec(spec)
    new = as_tree(emit_all(design(ls.spec, source_name=ls.source_name)))
    assert new != old
    # The write's checkpoints: one "prepare" per file of the unit (.h, .c, .json, .a2l), then the commit.
    events = ["prepare"] * sum("/" in rel for rel in new) + ["prepared", "commit", "swap", "committed"]
    last = len(events) - 1  # after "committed": the new unit is in place
    # Kill after step k of the write (a jittered instant after it), or at a random instant (None).
    plan = [0, last, 1, 3, None, 2, 4, None, 3, None]
    rng = random.Random(7)
    seen = {"old": 0, "new": 0, "window": 0}
    for it, k in enumerate(plan):
        # restore the old pair first
        assert CliRunner().invoke(app, ["synth", str(reduced_spec(tmp_path, 1300)), "--out", str(out)]).exit_code == 0
        assert tree(out) == old
        reduced_spec(tmp_path, mass=1350)
        trace.write_text("")
        with spawn([PY, "-c", SYNTH_DRIVER, str(trace), str(it), "synth", str(spec), "--out", str(out)],
                   stderr=subprocess.PIPE, stdout=subprocess.DEVNULL) as proc:
            t0, at = time.monotonic(), 0.2 + rng.random() * 0.8
            while proc.poll() is None and time.monotonic() - t0 < 30:
                if k is not None and len(trace.read_text().splitlines()) > k:
                    time.sleep(rng.random() * 0.01)
                    break
                if k is None and time.monotonic() - t0 > at:
                    break
                time.sleep(0.0005)
            proc.send_signal(signal.SIGKILL)
            _, err = proc.communicate()
        assert proc.returncode in (0, -signal.SIGKILL), err.decode()
        state = tree(out)
        names = [n for n in state if "/" not in n]
        got = {k2: v for k2, v in state.items() if k2.split("/")[0] == "mmst_table2"}
        assert got in (old, new), f"iteration {it}: neither the old nor the new artifacts"
        seen["old" if got == old else "new"] += 1
        event, _ = last_event(trace)
        if event in ("commit", "swap"):
            seen["window"] += 1
            assert len(names) <= 2
        else:
            assert names == ["mmst_table2"], (event, names)
    print(f"\nsynth kills: {seen}")
    assert seen["old"] and seen["new"]


@pytest.mark.skipif(not LINUX, reason="the atomic directory exchange is Linux-specific (renameat2)")
def test_sigkill_inside_the_window_leaves_a_complete_pair_and_is_cleaned(tmp_path):
    """Pause a write inside the named window (just before the exchange) and kill it there: the
    previous pair is in place, the staging directory holds the complete new pair, and the next
    write removes it."""
    out, trace = tmp_path / "out", tmp_path / "trace"
    write_artifacts(pair(0), out)
    trace.write_text("")
    with spawn([PY, "-c", LOOP_DRIVER, str(out), str(trace), "0", "0", "swap"]) as proc:
        deadline = time.monotonic() + 30
        while "swap" not in trace.read_text() and time.monotonic() < deadline:
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
    assert read_pair(out) == 0
    (stage,) = [n for n in os.listdir(out) if n != "car"]
    assert stage.startswith(".car.new-")
    assert {f: (out / stage / f).read_text() for f in os.listdir(out / stage)} == {
        k.split("/")[1]: v for k, v in pair(1, size=7919).items()}
    write_artifacts(pair(0), out)
    assert os.listdir(out) == ["car"] and read_pair(out) == 0


def test_bytes_are_written_as_they_are(tmp_path):
    png = b"\x89PNG\r\n\x1a\n\x00\xff" * 10
    write_artifacts({"car/plot.png": png, "car/car.h": "h\n"}, tmp_path)
    assert (tmp_path / "car/plot.png").read_bytes() == png
    assert write_artifacts({"car/plot.png": png, "car/car.h": "h\n"}, tmp_path) == []
