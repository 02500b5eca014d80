"""virco.outputs: only what virco recorded writing is replaced, atomically, by one run at a time.

The kill tests run the replacement in a subprocess whose ``_checkpoint`` (called before and
after every rename and removal) exits the process at step N, for every N, and then look at the
disk as the next run would find it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from virco import outputs
from virco.outputs import RECORD, OutputError


def tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (relative path -> bytes); links and folders by kind."""
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder).as_posix()
        if p.is_symlink():
            out[rel] = b"<link>"
        elif p.is_dir():
            out[rel + "/"] = b""
        elif not p.is_file():
            out[rel] = b"<special>"
        else:
            out[rel] = p.read_bytes()
    return out


OLD = {"virco.c": "int old;\n", "sub/design.json": "{\"old\": 1}\n"}
NEW = {"virco.c": "int new;\n", "virco.h": "#define NEW 1\n", "sub/design.json": "{}\n"}


def written(files: dict[str, str]) -> dict[str, bytes]:
    """What a folder written with ``files`` holds, apart from the record."""
    out = {k: v.encode() for k, v in files.items()}
    out.update({f"{d}/": b"" for d in {str(Path(k).parent) for k in files} if d != "."})
    return out


def contents(folder: Path) -> dict[str, bytes]:
    t = tree(folder)
    assert RECORD in t, f"{folder} holds no record"
    del t[RECORD]
    return t


# -- ownership -------------------------------------------------------------------------------


def test_folder_round_trip_and_record(tmp_path):
    out = tmp_path / "a" / "b" / "fw"  # missing parents are made
    outputs.replace_folder(out, OLD)
    assert contents(out) == written(OLD)
    record = json.loads((out / RECORD).read_text())
    assert record["files"]["virco.c"]["bytes"] == len(OLD["virco.c"])
    import hashlib
    assert record["files"]["virco.c"]["sha256"] == hashlib.sha256(b"int old;\n").hexdigest()
    outputs.replace_folder(out, NEW)
    assert contents(out) == written(NEW)
    assert sorted(p.name for p in out.parent.iterdir()) == ["fw"]  # no lock, no temporaries


@pytest.mark.parametrize("damage,needle", [
    (lambda out: (out / "notes.txt").write_text("mine"), "notes.txt was not written by virco"),
    (lambda out: (out / "virco.c").write_text("int mine;\n"), "virco.c was modified after"),
    (lambda out: (out / "virco.c").write_text("int ol\n"), "virco.c was modified after"),
    (lambda out: (out / "extra").mkdir(), "extra/ is a folder virco did not write"),
    (lambda out: (out / "sub" / "x.txt").write_text("mine"), "sub/x.txt was not written"),
    (lambda out: (out / "link").symlink_to("/etc/passwd"), "link is a link virco did not make"),
    (lambda out: (out / RECORD).write_text("{}"), f"{RECORD} is not a record virco wrote"),
    (lambda out: (out / RECORD).unlink(), "(the folder holds no .virco-owned.json record)"),
    (lambda out: os.mkfifo(out / "fifo"), "fifo was not written by virco"),
])
def test_a_folder_with_anything_not_virco_s_is_refused(tmp_path, damage, needle):
    out = tmp_path / "fw"
    outputs.replace_folder(out, OLD)
    damage(out)
    before = tree(tmp_path)
    with pytest.raises(OutputError, match="refusing to replace it") as exc:
        outputs.replace_folder(out, NEW)
    assert needle in str(exc.value) and str(out) in str(exc.value)
    assert tree(tmp_path) == before


def test_missing_recorded_files_and_empty_folders_are_replaced(tmp_path):
    out = tmp_path / "fw"
    outputs.replace_folder(out, OLD)
    (out / "virco.c").unlink()  # nothing of the user's is lost
    outputs.replace_folder(out, NEW)
    assert contents(out) == written(NEW)
    empty = tmp_path / "empty"
    empty.mkdir()
    outputs.replace_folder(empty, NEW)
    assert contents(empty) == written(NEW)


def test_a_foreign_folder_is_named_by_its_first_entry_without_reading_it_all(tmp_path):
    out = tmp_path / "home"
    for k in range(50):
        (out / f"d{k:02}").mkdir(parents=True)
        (out / f"d{k:02}" / "f").write_text("x")
    with pytest.raises(OutputError, match="d00 was not written by virco"):
        outputs.replace_folder(out, NEW)


def test_files_are_replaced_only_if_virco_wrote_them(tmp_path):
    f = tmp_path / "run.csv"
    outputs.write_file(f, "a\n", "--csv")
    record = outputs.file_record_path(f)
    assert record.name == ".run.csv.virco-owned.json" and f.read_text() == "a\n"
    outputs.write_file(f, "b\n", "--csv")  # virco's: replaced
    assert f.read_text() == "b\n"
    assert json.loads(record.read_text())["sha256"] == [
        __import__("hashlib").sha256(b"b\n").hexdigest()]
    f.write_text("edited by hand\n")  # the user's now
    with pytest.raises(OutputError, match="run.csv: was modified after virco wrote it"):
        outputs.write_file(f, "c\n", "--csv")
    assert f.read_text() == "edited by hand\n"
    outputs.write_file(f, "c\n", "--csv", force=True)
    assert f.read_text() == "c\n"
    mine = tmp_path / "README.md"
    mine.write_text("precious")
    with pytest.raises(OutputError, match=r"--plot .*README.md: exists and virco did not "
                                          r"write it .*--force"):
        outputs.write_file(mine, b"\x89PNG", "--plot")
    assert mine.read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".run.csv.virco-owned.json",
                                                          "README.md", "run.csv"]


@pytest.mark.parametrize("make,needle", [
    (lambda p: p.mkdir(), "is a folder; give a file name"),
    (lambda p: p.symlink_to(p.with_name("elsewhere")), "is a symbolic link"),
    (lambda p: os.mkfifo(p), "exists and is not a regular file"),
])
def test_a_file_output_that_is_no_regular_file_is_refused_even_with_force(tmp_path, make,
                                                                          needle):
    p = tmp_path / "out.json"
    make(p)
    with pytest.raises(OutputError, match=needle):
        outputs.write_file(p, "{}", "--json", force=True)


# -- paths -----------------------------------------------------------------------------------


@pytest.mark.parametrize("path,needle", [
    ("", "empty path"),
    (".", "names a folder by '.'"),
    ("..", "names a folder by '.'"),
    ("/", "names a folder by"),
    ("sub/..", "names a folder by"),
    ("a\0b", "NUL"),
    ("f/x", "is not a folder (a file is in the way)"),
    ("f/y/z", "is not a folder (a file is in the way)"),
    ("/proc/virco-test", "cannot write in /proc"),
    ("x" * 300, "is 300 bytes"),
    ("d/" * 2100 + "x", "path of"),
])
def test_bad_folder_paths(tmp_path, monkeypatch, path, needle):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "f").write_text("a file")
    before = tree(tmp_path)
    with pytest.raises(OutputError, match=None) as exc:
        outputs.replace_folder(path, NEW, "--out")
    assert needle in str(exc.value) and str(exc.value).startswith("--out")
    assert tree(tmp_path) == before


def test_the_current_folder_and_its_parents_are_refused(tmp_path, monkeypatch):
    work = tmp_path / "a" / "work"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    for path in (work, tmp_path / "a", str(work) + "/"):
        with pytest.raises(OutputError, match="is the current folder or holds it"):
            outputs.check_folder(path)


def test_a_symlinked_out_is_refused(tmp_path):
    real = tmp_path / "real"
    outputs.replace_folder(real, OLD)
    (tmp_path / "link").symlink_to(real)
    with pytest.raises(OutputError, match="is a symbolic link"):
        outputs.replace_folder(tmp_path / "link", NEW)
    assert contents(real) == written(OLD)


def test_unwritable_folder(tmp_path):
    if os.geteuid() == 0:  # root writes anywhere but in such file systems
        folder, needle = Path("/sys"), "cannot"
    else:
        folder, needle = tmp_path / "ro", "permission denied"
        folder.mkdir()
        folder.chmod(0o500)
    with pytest.raises(OutputError, match=f"--out {folder}/fw: {needle}"):
        outputs.replace_folder(folder / "fw", NEW)
    with pytest.raises(OutputError, match=f"--csv {folder}/x.csv: {needle}"):
        outputs.write_file(folder / "x.csv", "x", "--csv")
    assert not (folder / "fw").exists() and not (folder / "x.csv").exists()


def test_made_parent_folders_are_removed_when_nothing_is_written(tmp_path):
    with pytest.raises(RuntimeError):
        with outputs.claim_folder(tmp_path / "a" / "b" / "fw"):
            assert (tmp_path / "a" / "b").is_dir()
            raise RuntimeError("the work failed")
    assert list(tmp_path.iterdir()) == []


# -- atomic replacement, killed at every step ------------------------------------------------

KILL = textwrap.dedent("""
    import json, os, sys
    from virco import outputs
    kind, path, n, fallback, payload = sys.argv[1:]
    steps = []
    def checkpoint(step):
        steps.append(step)
        if len(steps) == int(n):
            os._exit(77)
    outputs._checkpoint = checkpoint
    if fallback == "1":
        outputs._renameat2 = None
    if kind == "folder":
        outputs.replace_folder(path, json.loads(payload))
    else:
        outputs.write_file(path, payload, "--csv")
    print(json.dumps(steps))
""")


def run_killed(kind, path, n, payload, fallback=False):
    return subprocess.run([sys.executable, "-c", KILL, kind, str(path), str(n),
                           "1" if fallback else "0", payload], capture_output=True, text=True)


def exchange_works(folder: Path) -> bool:
    a, b = folder / "probe_a", folder / "probe_b"
    a.mkdir()
    b.mkdir()
    try:
        return outputs._rename2(a, b, outputs._RENAME_EXCHANGE)
    finally:
        a.rmdir()
        b.rmdir()


@pytest.mark.parametrize("fallback", [False, True], ids=["renameat2", "fallback"])
def test_folder_replacement_killed_at_every_step(tmp_path, fallback):
    if not fallback and not exchange_works(tmp_path):
        # Not Linux, or a file system without RENAME_EXCHANGE: virco uses the fallback there.
        pytest.skip("renameat2(RENAME_EXCHANGE) is not available here")
    n, steps_seen = 1, None
    while True:
        work = tmp_path / f"kill{n}"
        out = work / "fw"
        outputs.replace_folder(out, OLD)
        r = run_killed("folder", out, n, json.dumps(NEW), fallback)
        if r.returncode == 0:
            steps_seen = json.loads(r.stdout)
            assert contents(out) == written(NEW)
            break
        assert r.returncode == 77, r.stderr
        # What the path holds at the instant of the kill.
        if out.exists():
            assert contents(out) in (written(OLD), written(NEW)), f"step {n}"
        else:
            assert fallback, f"step {n}: --out absent with renameat2"
            aside = [p for p in work.iterdir() if ".virco-old-" in p.name]
            assert len(aside) == 1 and contents(aside[0]) == written(OLD)
        # The next run cleans the leftovers (and restores an old folder moved aside).
        assert outputs.check_folder(out) == out
        outputs.replace_folder(out, {"third": "3\n"})
        assert contents(out) == written({"third": "3\n"})
        assert sorted(p.name for p in work.iterdir()) == ["fw"], f"step {n}"
        n += 1
    if fallback:
        assert steps_seen == ["aside", "moved aside", "renamed", "cleaned"]
    else:
        assert steps_seen == ["exchange", "exchanged", "cleaned"]
    assert n == len(steps_seen) + 1


KILL_CLI = textwrap.dedent("""
    import os, sys
    from virco import cli, outputs
    n = int(sys.argv[1])
    steps = []
    def checkpoint(step):
        steps.append(step)
        if len(steps) == n:
            os._exit(77)
    outputs._checkpoint = checkpoint
    sys.exit(cli.main(sys.argv[2:]))
""")


@pytest.mark.slow
def test_virco_generate_killed_at_every_step(tmp_path):
    """The command itself, killed at each step of replacing an earlier output of its own."""
    import shutil

    first = tmp_path / "first"
    assert subprocess.run([sys.executable, "-m", "virco", "generate", "--w0", "100", "--out",
                           first], capture_output=True).returncode == 0
    old = contents(first)
    n = 1
    while True:
        out = tmp_path / f"kill{n}" / "fw"
        shutil.copytree(first, out)
        r = subprocess.run([sys.executable, "-c", KILL_CLI, str(n), "generate", "--out", out],
                           capture_output=True, text=True)
        if r.returncode == 0:
            break
        assert r.returncode == 77, r.stderr
        now = contents(out)  # the complete old output or the complete new one
        assert set(now) == set(old)
        assert now == old or json.loads(now["design.json"])["device"]["observer"]["w0"] == 140.0
        outputs.check_folder(out)  # complete, virco's, and replaceable by the next run
        n += 1
    # exchange, exchanged, cleaned; or the fallback's aside, moved aside, renamed, cleaned
    assert n == (4 if exchange_works(tmp_path) else 5)


def test_a_killed_fallback_between_its_renames_is_restored(tmp_path):
    out = tmp_path / "fw"
    outputs.replace_folder(out, OLD)
    assert run_killed("folder", out, 2, json.dumps(NEW), fallback=True).returncode == 77
    assert not out.exists()
    with outputs.claim_folder(out):  # claiming restores the complete old folder
        assert contents(out) == written(OLD)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fw"]


def test_file_replacement_killed_at_every_step(tmp_path):
    n = 1
    while True:
        f = tmp_path / f"run{n}.csv"
        outputs.write_file(f, "old\n", "--csv")
        r = run_killed("file", f, n, "new\n")
        if r.returncode == 0:
            assert f.read_text() == "new\n"
            break
        assert r.returncode == 77, r.stderr
        assert f.read_text() in ("old\n", "new\n"), f"step {n}"
        outputs.write_file(f, "third\n", "--csv")  # still virco's: no --force needed
        assert f.read_text() == "third\n"
        n += 1
    assert json.loads(r.stdout) == ["record", "rename", "renamed", "cleaned"]
    names = sorted(p.name for p in tmp_path.iterdir())
    assert not [x for x in names if "virco-tmp" in x or "virco-lock" in x], names


def test_only_virco_s_own_leftovers_are_removed(tmp_path):
    out = tmp_path / "fw"
    outputs.replace_folder(out, OLD)
    theirs = [tmp_path / ".fw.virco-tmp-notes", tmp_path / ".fw.virco-tmp-12-zzzzzzzz",
              tmp_path / ".fw2.virco-tmp-12-abcdef01", tmp_path / "fw.virco-tmp-12-abcdef01"]
    for p in theirs:
        p.write_text("the user's")
    ours = tmp_path / ".fw.virco-tmp-4242-abcdef01"
    ours.mkdir()
    (ours / "virco.c").write_text("half written")
    outputs.replace_folder(out, NEW)
    assert not ours.exists()
    assert all(p.read_text() == "the user's" for p in theirs)


# -- two runs at once ------------------------------------------------------------------------

HOLD = textwrap.dedent("""
    import json, sys, time
    from pathlib import Path
    from virco import outputs
    out, ready, go, payload = sys.argv[1:]
    with outputs.claim_folder(out) as claim:
        Path(ready).touch()
        while not Path(go).exists():
            time.sleep(0.01)
        claim.write(json.loads(payload))
""")


def virco(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "virco", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd)


@pytest.mark.slow
def test_a_second_run_on_a_claimed_folder_is_refused_cleanly(tmp_path):
    out = tmp_path / "fw"
    ready, go = tmp_path / "ready", tmp_path / "go"
    first = subprocess.Popen([sys.executable, "-c", HOLD, out, ready, go, json.dumps(NEW)])
    try:
        for _ in range(3000):
            if ready.exists() or first.poll() is not None:
                break
            __import__("time").sleep(0.01)
        assert ready.exists()
        r = virco("generate", "--out", out)
        assert r.returncode == 2
        assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
        assert f"--out {out}: another virco run is writing it now" in r.stderr
        go.touch()
        assert first.wait(60) == 0
    finally:
        first.kill()
    assert contents(out) == written(NEW)


@pytest.mark.slow
def test_two_concurrent_generates_end_with_one_complete_result(tmp_path):
    out = tmp_path / "fw"
    runs = [subprocess.Popen([sys.executable, "-m", "virco", "generate", "--w0", w0, "--out",
                              out], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for w0 in ("100", "200")]
    results = [(p.wait(120), p.stderr.read()) for p in runs]
    for p in runs:
        p.stdout.close()
        p.stderr.close()
    assert all(rc in (0, 2) for rc, _ in results) and any(rc == 0 for rc, _ in results)
    for rc, err in results:
        assert "Traceback" not in err
        if rc == 2:
            assert err.count("\n") == 1 and "another virco run is writing it now" in err
    outputs.check_folder(out)  # complete and virco's
    w0 = json.loads((out / "design.json").read_text())["device"]["observer"]["w0"]
    assert w0 in (100.0, 200.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fw"]


# -- what is saved into an output while a run works -----------------------------------------


@pytest.mark.parametrize("fallback", [False, True], ids=["renameat2", "fallback"])
def test_a_note_saved_into_the_folder_during_the_work_is_kept(tmp_path, monkeypatch, fallback):
    """Saved before the swap (seen by the check repeated there) or at the very instant of it
    (seen on the old folder once moved off its name, which is then put back): either way the
    command refuses and the folder, the note in it, is as the user left it."""
    if fallback:
        monkeypatch.setattr(outputs, "_renameat2", None)
    elif not exchange_works(tmp_path):
        pytest.skip("renameat2(RENAME_EXCHANGE) is not available here")
    for when in ("during the work", "at the swap"):
        out = tmp_path / when.replace(" ", "_") / "fw"
        outputs.replace_folder(out, OLD)

        def note(step, out=out, when=when):
            if when == "at the swap" and step in ("exchange", "aside"):
                (out / "notes.txt").write_text("the user's note")

        monkeypatch.setattr(outputs, "_checkpoint", note)
        with pytest.raises(OutputError, match="changed while this run worked.*notes.txt was not "
                                              "written by virco"):
            with outputs.claim_folder(out) as claim:
                tmp = claim.temporary()
                outputs.write_tree(tmp, NEW)
                if when == "during the work":
                    (out / "notes.txt").write_text("the user's note")
                claim.commit(tmp)
        monkeypatch.setattr(outputs, "_checkpoint", lambda step: None)
        assert contents(out) == {**written(OLD), "notes.txt": b"the user's note"}, when
        assert sorted(p.name for p in out.parent.iterdir()) == ["fw"], when


@pytest.mark.slow
def test_virco_generate_keeps_a_note_saved_at_the_instant_of_the_swap(tmp_path):
    out = tmp_path / "fw"
    assert subprocess.run([sys.executable, "-m", "virco", "generate", "--w0", "100", "--out",
                           out], capture_output=True).returncode == 0
    old = tree(out)
    hook = textwrap.dedent("""
        import sys
        from pathlib import Path
        from virco import cli, outputs
        def checkpoint(step):
            if step in ("exchange", "aside"):
                Path(sys.argv[1], "notes.txt").write_text("saved while generate ran")
        outputs._checkpoint = checkpoint
        sys.exit(cli.main(["generate", "--out", sys.argv[1]]))
    """)
    r = subprocess.run([sys.executable, "-c", hook, out], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert f"--out {out}: changed while this run worked" in r.stderr
    assert tree(out) == {**old, "notes.txt": b"saved while generate ran"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fw"]


def test_an_output_that_appears_during_the_work_is_not_replaced(tmp_path):
    folder, file = tmp_path / "fw", tmp_path / "run.json"
    with pytest.raises(OutputError, match="--out .*fw: changed while this run worked.*did not "
                                          "exist when the run began"):
        with outputs.claim_folder(folder) as claim:
            folder.write_text("made by someone else meanwhile")
            claim.write(NEW)
    assert folder.read_text() == "made by someone else meanwhile"
    for force in (False, True):
        with pytest.raises(OutputError, match="--json .*run.json: changed while this run "
                                              "worked.*did not exist"):
            with outputs.claim_file(file, "--json", force=force) as claim:
                file.write_text("the user's")
                claim.write("{}\n")
        assert file.read_text() == "the user's"
        assert not outputs.file_record_path(file).exists()
        file.unlink()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fw"]


@pytest.mark.parametrize("when", ["during the work", "at the swap"])
def test_an_earlier_json_edited_during_the_run_is_kept(tmp_path, monkeypatch, when):
    f = tmp_path / "run.json"
    outputs.write_file(f, '{"old": 1}\n', "--json")
    record = outputs.file_record_path(f).read_bytes()

    def edit(step):
        if when == "at the swap" and step == "rename":
            f.write_text('{"old": 1, "the user\'s": 2}\n')

    monkeypatch.setattr(outputs, "_checkpoint", edit)
    if when == "at the swap" and not outputs.atomic_exchange_available():
        pytest.skip("renameat2 is not available here")
    with pytest.raises(OutputError, match="--json .*run.json: changed while this run worked.*"
                                          "modified"):
        with outputs.claim_file(f, "--json") as claim:
            if when == "during the work":
                f.write_text('{"old": 1, "the user\'s": 2}\n')
            claim.write('{"new": 1}\n')
    assert f.read_text() == '{"old": 1, "the user\'s": 2}\n'
    assert outputs.file_record_path(f).read_bytes() == record
    assert sorted(p.name for p in tmp_path.iterdir()) == [".run.json.virco-owned.json",
                                                          "run.json"]


def test_a_lock_file_virco_did_not_make_is_never_removed(tmp_path):
    out = tmp_path / "fw"
    lock = tmp_path / ".fw.virco-lock"
    lock.write_text("the user's file, by an unlucky name")
    outputs.replace_folder(out, NEW)
    assert contents(out) == written(NEW)
    assert lock.read_text() == "the user's file, by an unlucky name"
    f = tmp_path / "a.csv"
    flock = tmp_path / ".a.csv.virco-lock"
    flock.write_bytes(b"")
    outputs.write_file(f, "x\n", "--csv")
    assert flock.exists() and flock.read_bytes() == b""
    # A lock file a killed run of virco left (its mark, this user's) is removed.
    flock.write_bytes(outputs._LOCK_MARK)
    outputs.write_file(f, "y\n", "--csv")
    assert not flock.exists()
    # And a run's own lock is gone when it ends.
    outputs.replace_folder(tmp_path / "g", NEW)
    assert not (tmp_path / ".g.virco-lock").exists()


def test_an_output_removed_during_the_work_is_written_anew(tmp_path):
    folder, file = tmp_path / "fw", tmp_path / "run.json"
    outputs.replace_folder(folder, OLD)
    outputs.write_file(file, "old\n", "--json")
    with outputs.claim_folder(folder) as claim:
        import shutil
        shutil.rmtree(folder)
        claim.write(NEW)
    assert contents(folder) == written(NEW)
    with outputs.claim_file(file, "--json") as claim:
        file.unlink()
        claim.write("new\n")
    assert file.read_text() == "new\n"
