"""The ``virco`` command against a hostile user: every subcommand, bad paths, bad numbers, bad
files. Each must exit 2 with one line on stderr naming the file, option or key and the rule,
before any work, writing nothing: no traceback.

Most cases run :func:`virco.cli.main` in this process (the same code path as the installed
command, and fast); a few run the command as a subprocess for what only a real process shows
(argv bytes that are not UTF-8, the top-level error handler).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import require_tool
from virco import cli, outputs
from virco.design.device import default_device_path

ROOT = Path(__file__).resolve().parent.parent
FLOAT_FOLDER = ROOT / "firmware_c" / "eggsense_table1_float"
BIG = "1" + "0" * 400


def snapshot(folder: Path) -> dict:
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder).as_posix()
        out[rel] = ("link" if p.is_symlink() else "dir" if p.is_dir()
                    else p.read_bytes() if p.is_file() else "special")
    return out


@pytest.fixture
def hostile(tmp_path, monkeypatch):
    """A working folder a careless or hostile user has filled."""
    monkeypatch.chdir(tmp_path)
    device = default_device_path().read_text()
    (tmp_path / "dev.toml").write_text(device)
    (tmp_path / "big.toml").write_text(device.replace("m = 8.0e-6", f"m = {BIG}"))
    (tmp_path / "bigcount.toml").write_text(device + f"\n[faults]\nmax_rejected = {BIG}\n")
    (tmp_path / "deep.toml").write_text(device + "\n[plant2]\na = " + "[" * 5000 + "]" * 5000
                                        + "\n")
    (tmp_path / "latin1.toml").write_bytes(device.replace("# ", "# é ", 1).encode("latin-1"))
    (tmp_path / "utf16.toml").write_bytes(device.encode("utf-16"))
    (tmp_path / "longkey.toml").write_text(device.replace("[plant]", "[plant]\n" + "k" * 4096
                                                          + " = 1"))
    (tmp_path / "longstr.toml").write_text(device.replace("Ts = 1.0e-3", 'Ts = 1.0e-3\nmethod = "'
                                                          + "z" * 4096 + '"'))
    (tmp_path / "notes.txt").write_text("the user's notes")
    (tmp_path / "README.md").write_text("the user's readme")
    (tmp_path / "README.toml").write_text("# the user's device file\n")
    (tmp_path / "userdir").mkdir()
    (tmp_path / "userdir" / "mine.txt").write_text("the user's")
    (tmp_path / "link").symlink_to("userdir")
    (tmp_path / "free_latin1.csv").write_bytes(b"t,x\n0.0,1e-4\n0.001,1.0e-4 \xe9\n")
    (tmp_path / "free_nul.csv").write_bytes(b"t,x\n0.0,1e-4\n0.001,\x001e-4\n")
    (tmp_path / "free_big.csv").write_text(f"t,x\n0.0,{BIG}\n0.001,1e-4\n")
    (tmp_path / "free_nan.csv").write_text("t,x\n0.0,nan\n0.001,1e-4\n")
    (tmp_path / "free_field.csv").write_text('t,x\n0.0,"' + "1" * 200_000 + '"\n')
    (tmp_path / "free_col.csv").write_text("t," + "x" * 4096 + "\n0.0,1e-4\n")
    os.mkfifo(tmp_path / "fifo.toml")  # opening it for reading waits for a writer
    (tmp_path / "bad_design").mkdir()
    for name in ("virco.c", "virco.h"):
        (tmp_path / "bad_design" / name).write_text("/* */\n")
    (tmp_path / "bad_design" / "design.json").write_text("{not json")
    return tmp_path


FREE = ["--free-response", "free_latin1.csv", "--mass", "8e-6"]

#: (id, argv, what the one line must contain). Paths are relative to the hostile folder.
CASES = [
    # -- generate: paths
    ("out under a file", ["generate", "--out", "notes.txt/fw"],
     "--out notes.txt/fw: ", "notes.txt is not a folder (a file is in the way)"),
    ("out in /proc", ["generate", "--out", "/proc/virco-fw"],
     "--out /proc/virco-fw: cannot write in /proc"),
    ("out dot", ["generate", "--out", "."], "--out .: names a folder by '.'"),
    ("out dotdot", ["generate", "--out", ".."], "--out ..: names a folder by '.'"),
    ("out symlink", ["generate", "--out", "link"], "--out link: is a symbolic link"),
    ("out foreign folder", ["generate", "--out", "userdir"],
     "--out userdir: refusing to replace it: mine.txt was not written by virco"),
    ("out a file", ["generate", "--out", "notes.txt"],
     "--out notes.txt: exists and is not a folder"),
    ("out name too long", ["generate", "--out", "f" * 300], "is 300 bytes"),
    ("out path too long", ["generate", "--out", "d/" * 2100], "path of 4200 bytes"),
    ("out empty", ["generate", "--out", ""], "--out '': empty path"),
    # -- generate: device files and numbers
    ("400-digit number", ["generate", "--device", "big.toml", "--out", "fw"],
     "big.toml: plant.m = 100000000000...(401 digits) [kg] is too large"),
    ("400-digit count", ["generate", "--device", "bigcount.toml", "--out", "fw"],
     "bigcount.toml: faults.max_rejected = 100000000000...(401 digits)"),
    ("deep nesting", ["generate", "--device", "deep.toml", "--out", "fw"],
     "deep.toml: not a device file: values nested too deeply"),
    ("latin-1 device", ["generate", "--device", "latin1.toml", "--out", "fw"],
     "latin1.toml: line 1: byte 0xe9 is not UTF-8"),
    ("utf-16 device", ["generate", "--device", "utf16.toml", "--out", "fw"],
     "utf16.toml: line 1: byte 0xff is not UTF-8"),
    ("device /dev/zero", ["generate", "--device", "/dev/zero", "--out", "fw"],
     "/dev/zero: not a device file (not a regular file)"),
    ("device a FIFO", ["generate", "--device", "fifo.toml", "--out", "fw"],
     "fifo.toml: not a device file (not a regular file)"),
    ("record a FIFO", ["identify", "--free-response", "fifo.toml", "--mass", "8e-6", "--out",
                       "d.toml"], "fifo.toml: not a record (not a regular file)"),
    ("device a folder", ["generate", "--device", "userdir", "--out", "fw"],
     "userdir: not a device file (not a regular file)"),
    ("device missing", ["generate", "--device", "nothere.toml", "--out", "fw"],
     "nothere.toml: cannot read device file: No such file or directory"),
    ("4 KB key", ["generate", "--device", "longkey.toml", "--out", "fw"],
     "longkey.toml: unknown key plant.kkkk"),
    ("4 KB choice", ["generate", "--device", "longstr.toml", "--out", "fw"],
     "longstr.toml: sampling.method = 'zzzz"),
    ("--set 400 digits", ["generate", "--set", f"m={BIG}", "--out", "fw"],
     "--set m=10000000000000000000...(401 characters): must be a finite number [kg]"),
    ("--set inf", ["generate", "--set", "K_i=inf", "--out", "fw"],
     "--set K_i=inf: must be a finite number"),
    ("--set huge count", ["generate", "--set", "max_rejected=1e300", "--out", "fw"],
     "faults.max_rejected = 1e+300 [-] is too large to be counted exactly"),
    ("--w0 nan", ["generate", "--w0", "nan", "--out", "fw"],
     "argument --w0: nan is not a finite number"),
    ("--w0 1e400", ["generate", "--w0", "1e400", "--out", "fw"],
     "argument --w0: inf is not a finite number"),
    ("unknown option", ["generate", "--out", "fw", "--bogus"],
     "unrecognized arguments: --bogus"),
    # -- simulate
    ("--noise nan", ["simulate", "--noise", "nan"], "argument --noise: nan is not a finite"),
    ("--noise 1 m", ["simulate", "--noise", "1"], "--noise 1.0: camera noise RMS must be in"),
    ("--plot missing folder", ["simulate", "--plot", "nothere/fig.png"],
     "--plot nothere/fig.png: the folder", "nothere does not exist"),
    ("--plot not a figure", ["simulate", "--plot", "fig.txt"],
     "--plot fig.txt: the name must end in .png, .pdf, .svg"),
    ("--csv onto README", ["simulate", "--csv", "README.md"],
     "--csv README.md: exists and virco did not write it", "--force"),
    ("--csv a folder", ["simulate", "--csv", "userdir"], "--csv userdir: is a folder"),
    ("--csv symlink", ["simulate", "--csv", "link"], "--csv link: is a symbolic link"),
    ("--csv and --plot the same", ["simulate", "--csv", "a.png", "--plot", "a.png"],
     "--plot a.png: the same file as --csv"),
    ("--latency huge", ["simulate", "--latency", "9" * 30], "--latency 999"),
    ("--seed negative", ["simulate", "--seed", "-1"], "--seed -1: must be a whole number"),
    ("--hold a year", ["simulate", "--hold", "3e7"], "--hold 30000000.0: must be in (0, 60] s"),
    ("--stiffness huge", ["simulate", "--stiffness", "1e300"],
     "--stiffness 1e+300: K_Oo must be in [0, 1] N/m"),
    ("--firmware a file", ["simulate", "--firmware", "notes.txt"],
     "--firmware notes.txt: no such folder"),
    ("--firmware foreign", ["simulate", "--firmware", "userdir"],
     "--firmware userdir: not a folder written by virco generate (no design.json)"),
    ("--firmware bad json", ["simulate", "--firmware", "bad_design"],
     "--firmware bad_design: bad_design/design.json is not a design record virco wrote"),
    ("--json onto README", ["simulate", "--json", "README.md"],
     "--json README.md: exists and virco did not write it"),
    ("--json and --csv the same", ["simulate", "--csv", "r.json", "--json", "r.json"],
     "--json r.json: the same file as --csv"),
    # -- sweep
    ("sweep --json missing folder", ["sweep", "--json", "nothere/s.json"],
     "--json nothere/s.json: the folder"),
    ("sweep --json onto a user file", ["sweep", "--json", "notes.txt"],
     "--json notes.txt: exists and virco did not write it"),
    ("--runs 0", ["sweep", "--runs", "0"], "--runs 0: must be a whole number in [1,"),
    ("--runs huge", ["sweep", "--runs", "9" * 30], "--runs 999"),
    ("--jobs 0", ["sweep", "--jobs", "0"], "--jobs 0: must be a whole number"),
    ("--seed huge", ["sweep", "--seed", "9" * 30], "--seed 999"),
    ("sweep --w0 nan", ["sweep", "--w0", "nan"], "argument --w0: nan is not a finite"),
    # -- tune
    ("tune 1e12 designs", ["tune", "--w0", "0:1e9:1e-3"], "--w0 '0:1e9:1e-3': 1e+12 values"),
    ("tune --K_i nan", ["tune", "--K_i", "nan"], "--K_i 'nan': values must be finite"),
    ("tune --plot missing", ["tune", "--plot", "nothere/t.png"], "--plot nothere/t.png: the"),
    ("tune --plot onto README", ["tune", "--plot", "README.md"],
     "--plot README.md: the name must end in"),
    ("tune --plot user's png", ["tune", "--plot", "user.png"],
     "--plot user.png: exists and virco did not write it"),
    ("tune --json a folder", ["tune", "--json", "userdir"], "--json userdir: is a folder"),
    # -- identify
    ("identify --json onto --out", ["identify", *FREE, "--out", "d.toml", "--json", "d.toml"],
     "--json d.toml: the same file as --out"),
    ("record latin-1", ["identify", *FREE, "--out", "d.toml"],
     "free_latin1.csv: line 3: byte 0xe9 is not UTF-8: a record is UTF-8 text"),
    ("record NUL", ["identify", "--free-response", "free_nul.csv", "--mass", "8e-6", "--out",
                    "d.toml"], "free_nul.csv: line 3: a NUL character"),
    ("record 400 digits", ["identify", "--free-response", "free_big.csv", "--mass", "8e-6",
                           "--out", "d.toml"],
     "free_big.csv: line 2, column x: 100000000000000000000000000000...(401 characters) "
     "breaks the rule: every value must be a finite number"),
    ("record nan", ["identify", "--free-response", "free_nan.csv", "--mass", "8e-6", "--out",
                    "d.toml"], "free_nan.csv: line 2, column x: nan breaks the rule"),
    ("record 200 KB field", ["identify", "--free-response", "free_field.csv", "--mass", "8e-6",
                             "--out", "d.toml"], "free_field.csv: line 2: not CSV"),
    ("record 4 KB column", ["identify", "--free-response", "free_col.csv", "--mass", "8e-6",
                            "--out", "d.toml"], "free_col.csv: line 1: unknown column 'xxxx"),
    ("record /dev/zero", ["identify", "--free-response", "/dev/zero", "--mass", "8e-6",
                          "--out", "d.toml"], "/dev/zero: not a record (not a regular file)"),
    ("identify --out existing", ["identify", *FREE, "--out", "README.toml"],
     "--out README.toml: exists and virco did not write it", "--force"),
    ("identify --out not toml", ["identify", *FREE, "--out", "notes.txt"],
     "--out notes.txt: a device file's name ends in .toml"),
    ("identify --out missing folder", ["identify", *FREE, "--out", "nothere/d.toml"],
     "--out nothere/d.toml: the folder"),
    ("identify --mass nan", ["identify", "--free-response", "free_nan.csv", "--mass", "nan",
                             "--out", "d.toml"], "argument --mass: nan is not a finite"),
    ("identify --mass 0", ["identify", *FREE[:3], "0", "--out", "d.toml"],
     "--mass 0.0: plant.m = 0.0 [kg] breaks the rule"),
    # -- build
    ("build onto a user folder", ["build", "--device", "dev.toml", "--out", "userdir"],
     "--out userdir: refusing to replace it: mine.txt was not written by virco"),
    ("build onto a file", ["build", "--device", "dev.toml", "--out", "notes.txt"],
     "--out notes.txt: exists and is not a folder"),
    ("build --out under a file", ["build", "--device", "dev.toml", "--out", "notes.txt/b"],
     "notes.txt is not a folder"),
    ("build --name traversal", ["build", *FREE, "--name", "../../etc/x", "--out", "b"],
     "--name '../../etc/x': a device name is"),
    ("build deep device", ["build", "--device", "deep.toml", "--out", "b"],
     "deep.toml: not a device file: values nested too deeply"),
    ("build both inputs", ["build", "--device", "dev.toml", *FREE, "--out", "b"],
     "give either --device FILE or --free-response"),
    # -- verify
    ("verify a user folder", ["verify", "userdir"], "no manifest.json"),
    ("verify a file", ["verify", "notes.txt"], "notes.txt: not a folder"),
    # -- cross
    ("cross foreign folder", ["cross", "--folder", "userdir"],
     "--folder userdir: not a folder written by virco generate"),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_hostile_input_is_one_line_exit_2_and_writes_nothing(hostile, capsys, case):
    _, argv, *needles = case
    if argv[0] == "tune" and "user.png" in argv:
        (hostile / "user.png").write_bytes(b"\x89PNG the user's figure")
    before = snapshot(hostile)
    try:
        status = cli.main(argv)
    except SystemExit as exc:  # argparse's errors
        status = exc.code
    out, err = capsys.readouterr()
    assert status == 2, (status, err)
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith(f"virco {argv[0]}: error: "), err
    for needle in needles:
        assert needle in err, err
    assert len(err) < 400, f"{len(err)} characters: {err[:400]}"
    assert snapshot(hostile) == before


def test_cross_report_onto_a_users_file_is_refused_before_building(hostile, capsys):
    require_tool("arm-none-eabi-gcc")
    before = snapshot(hostile)
    assert cli.main(["cross", "--folder", str(FLOAT_FOLDER), "--report", "README.md"]) == 2
    _, err = capsys.readouterr()
    assert err.count("\n") == 1 and "--report README.md: exists and virco did not" in err, err
    assert snapshot(hostile) == before


@pytest.mark.slow
def test_an_earlier_virco_file_is_replaced_and_force_replaces_the_users(hostile, capsys):
    """The other side of the refusals: what virco wrote, and --force, go through."""
    outputs.write_file(hostile / "fig.png", b"old figure", "--plot")
    before = snapshot(hostile)
    try:
        cli.main(["tune", "--w0", "140", "--no-tracking", "--plot", "fig.png"])
    except ModuleNotFoundError:
        pytest.skip("matplotlib is not installed")
    assert (hostile / "fig.png").read_bytes().startswith(b"\x89PNG")
    assert sorted(set(snapshot(hostile)) - set(before)) == []
    assert cli.main(["tune", "--w0", "140", "--no-tracking", "--plot", "user.png"]) == 0
    (hostile / "theirs.png").write_bytes(b"the user's")
    assert cli.main(["tune", "--w0", "140", "--no-tracking", "--plot", "theirs.png"]) == 2
    assert cli.main(["tune", "--w0", "140", "--no-tracking", "--plot", "theirs.png",
                     "--force"]) == 0
    assert (hostile / "theirs.png").read_bytes().startswith(b"\x89PNG")
    capsys.readouterr()


def run(*args, cwd):
    return subprocess.run([sys.executable, "-m", "virco", *args], capture_output=True, cwd=cwd)


def test_a_path_that_is_not_utf8_is_shown_escaped(hostile):
    r = run("generate", "--out", os.fsdecode(b"notes.txt/caf\xe9"), cwd=hostile)
    err = r.stderr.decode("utf-8")
    assert r.returncode == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert "notes.txt is not a folder" in err and "\\udce9" in err


@pytest.mark.slow
def test_the_command_prints_one_line_for_argparse_and_for_virco(hostile):
    for args, needle in ((["simulate", "--noise", "nan"], "argument --noise: nan"),
                         (["generate", "--out", "userdir"], "mine.txt was not written"),
                         (["nosuchcommand"], "invalid choice: 'nosuchcommand'")):
        r = run(*args, cwd=hostile)
        err = r.stderr.decode()
        assert r.returncode == 2 and err.count("\n") == 1 and needle in err, err


# -- nothing of another user runs -----------------------------------------------------------


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """The build cache at a folder of the test's (as it would be in the shared temp folder)."""
    from virco.harness.runners import firmware

    path = tmp_path / "cache"
    monkeypatch.setenv("VIRCO_BUILD_CACHE", str(path))
    monkeypatch.setattr(firmware, "_fallback", None)
    return path


def _planted(cache: Path, victim: Path) -> bytes:
    """A library of other code put at the name the victim's would have in the cache."""
    from virco.harness.runners.firmware import build_shared

    real = build_shared(ROOT / "firmware_c" / "eggsense_table1")  # another controller
    lib = build_shared(victim)
    planted = real.read_bytes()
    lib.write_bytes(planted)
    return planted


@pytest.mark.slow
@pytest.mark.parametrize("how", ["writable by others", "another user's", "a link"])
def test_a_cache_folder_that_is_not_the_users_alone_is_never_loaded_from(cache, tmp_path, how):
    from virco.harness.runners.firmware import Firmware, build_shared

    planted = _planted(cache, FLOAT_FOLDER)
    if how == "writable by others":
        os.chmod(cache, 0o777)
    elif how == "another user's":
        if os.getuid() != 0:
            pytest.skip("making a folder another user's needs root")
        os.chown(cache, 65534, 65534)
    else:
        moved = tmp_path / "elsewhere"
        cache.rename(moved)
        cache.symlink_to(moved)
    lib = build_shared(FLOAT_FOLDER)
    assert cache not in lib.parents and lib.read_bytes() != planted
    st = os.stat(lib.parent)
    assert st.st_uid == os.getuid() and st.st_mode & 0o077 == 0
    assert Firmware(FLOAT_FOLDER, library=lib).real == "float"
    assert Firmware(FLOAT_FOLDER).library == lib  # the fresh folder, again


@pytest.mark.slow
def test_a_cached_library_is_used_only_with_its_recorded_hash(cache):
    from virco.harness.runners.firmware import build_shared

    lib = build_shared(FLOAT_FOLDER)
    assert stat_mode(cache) == 0o700
    good = lib.read_bytes()
    planted = _planted(cache, FLOAT_FOLDER)
    assert planted != good
    again = build_shared(FLOAT_FOLDER)
    assert again == lib and again.read_bytes() == good  # compiled anew, not loaded


def stat_mode(path: Path) -> int:
    import stat
    return stat.S_IMODE(os.lstat(path).st_mode)


@pytest.mark.parametrize("name", ['free\n[device]\nserial = "SN9999"\n.csv', "free\r.csv",
                                  "free\u202e.vsc.csv", os.fsdecode(b"free\xe9.csv")])
def test_identify_refuses_a_record_name_that_would_write_lines_into_the_device_file(
        hostile, capsys, name):
    """The records' names go into the device file's comments: a newline in one would add
    [device] tables to the file."""
    (hostile / name).write_bytes((ROOT / "examples" / "SN0042_free.csv").read_bytes())
    before = snapshot(hostile)
    for argv in (["identify", "--free-response", name, "--mass", "8.1e-6", "--out", "d.toml"],
                 ["identify", "--free-response", "free_latin1.csv", "--steps", name, "--mass",
                  "8.1e-6", "--out", "d.toml"],
                 ["build", "--free-response", name, "--mass", "8.1e-6", "--serial", "SN1",
                  "--out", "b"]):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "the file's name holds" in err, err
        assert ascii(name) in err and "written into the device file's comments" in err
        assert snapshot(hostile) == before


# -- refused before the work, in one line -----------------------------------------------------


def _one_line_exit_2(capsys, argv) -> tuple[str, str]:
    try:
        status = cli.main(argv)
    except SystemExit as exc:
        status = exc.code
    out, err = capsys.readouterr()
    assert status == 2 and err.count("\n") == 1 and "Traceback" not in err, (status, err)
    return out, err


@pytest.mark.parametrize("argv, needle", [
    (["tune", "--w0", "140,150,1e9", "--no-tracking"],
     "--w0 '140,150,1e9': the value 1e+09: observer.w0 = 1000000000.0 rad/s is outside the "
     "plausible range"),
    (["tune", "--k-i", "7e4,1e12", "--no-tracking"], "--k-i '7e4,1e12': the value 1e+12"),
    (["tune", "--w0", "100:300:1", "--stiffness", "0.001:0.02:0.001"],
     "--stiffness 0.001:0.02:0.001: 20 stiffnesses x 201 designs = 4020 tracking runs; at most "
     "3000"),
])
def test_tune_refuses_its_whole_grid_before_the_first_row(hostile, capsys, argv, needle):
    out, err = _one_line_exit_2(capsys, argv)
    assert needle in err, err
    assert out == "", out  # no row was computed, no header printed


@pytest.mark.parametrize("argv, needle", [
    (["generate", "--set", "i_max=2000", "--out", "fw"],
     "--set i_max=2000: controller.i_max = 2000.0 A is outside the plausible range"),
    (["generate", "--set", "w0=-1", "--out", "fw"], "--set w0=-1: observer.w0 = -1.0"),
    (["generate", "--w0", "1e9", "--out", "fw"], "--w0 1000000000.0: observer.w0"),
])
def test_an_override_error_names_the_option_not_the_default_device_file(hostile, capsys, argv,
                                                                      needle):
    _, err = _one_line_exit_2(capsys, argv)
    assert needle in err and default_device_path().name not in err, err


def test_a_file_output_whose_temporaries_would_be_too_long_is_refused_first(hostile, capsys):
    """A long suffix: the temporary ``.NAME.virco-tmp-TOKEN.SUFFIX`` holds it twice."""
    name = "a." + "j" * 150
    _, err = _one_line_exit_2(capsys, ["simulate", "--json", name])
    assert f"--json {name[:60]}...: name" in err and "its temporaries add" in err, err
    assert not [p for p in hostile.iterdir() if "virco-tmp" in p.name]


@pytest.fixture
def mounts(tmp_path):
    """tmpfs mounts made for a test (root only; skipped elsewhere), unmounted after it."""
    made = []

    def mount(name: str, options: str) -> Path:
        if os.getuid() != 0:
            pytest.skip("mounting a file system needs root")
        point = tmp_path / name
        point.mkdir()
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(point)],
                           capture_output=True)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
        made.append(point)
        return point

    yield mount
    for point in reversed(made):
        subprocess.run(["umount", "-l", str(point)], capture_output=True)


def test_an_out_that_is_a_mount_point_is_refused_before_the_work(hostile, capsys, mounts):
    point = mounts("m", "size=1m")
    out, err = _one_line_exit_2(capsys, ["generate", "--out", str(point)])
    assert f"--out {point}: is a mount point" in err and out == "", err
    assert list(point.iterdir()) == []


def test_a_read_only_file_system_is_named_so(hostile, capsys, mounts):
    point = mounts("ro", "size=1m,ro")
    for argv, option in ((["generate", "--out", str(point / "fw")], "--out"),
                         (["simulate", "--json", str(point / "r.json")], "--json")):
        _, err = _one_line_exit_2(capsys, argv)
        assert f"{option} {point}/" in err and "read-only file system" in err, err
        assert "permission denied" not in err


@pytest.mark.slow
def test_a_full_disk_names_the_output_and_writes_nothing(hostile, capsys, mounts):
    point = mounts("full", "size=16k")
    _, err = _one_line_exit_2(capsys, ["generate", "--out", str(point / "fw")])
    assert f"--out {point / 'fw'}: cannot write it in {point}: No space left on device" in err
    assert "nothing of it was replaced" in err
    assert list(point.iterdir()) == []


@pytest.mark.slow
def test_an_old_folder_that_cannot_be_removed_is_left_with_a_note_not_a_failure(
        hostile, capsys, mounts):
    """The new folder is in place: the run succeeded (exit 0), and says what it left."""
    from virco import outputs as out_module

    mounts("probe", "size=64k")  # skips where nothing can be mounted

    assert cli.main(["generate", "--w0", "100", "--out", "fw"]) == 0
    capsys.readouterr()
    blocked = []

    def block(step):
        """The old folder, off its name, made undeletable and still virco's: its virco.c
        bind-mounted over by a copy of the same bytes (a mount point cannot be unlinked)."""
        if step in ("exchanged", "moved aside") and not blocked:
            old = next(p for p in hostile.iterdir() if p.is_dir() and p.name.startswith(
                (".fw.virco-tmp-", ".fw.virco-old-")))
            copy = hostile.parent / "virco.c.copy"
            copy.write_bytes((old / "virco.c").read_bytes())
            subprocess.run(["mount", "--bind", str(copy), str(old / "virco.c")], check=True)
            blocked.append(old / "virco.c")

    if os.getuid() != 0:
        pytest.skip("making a folder undeletable here needs root (a mount inside it)")
    saved = out_module._checkpoint
    out_module._checkpoint = block
    try:
        status = cli.main(["generate", "--out", "fw"])
    finally:
        out_module._checkpoint = saved
        for sub in blocked:
            subprocess.run(["umount", "-l", str(sub)], capture_output=True)
    _, err = capsys.readouterr()
    assert status == 0, err
    assert err.count("\n") == 1 and err.startswith("virco: note: --out fw: the old output, "
                                                   "now at .fw.virco-tmp-"), err
    import json
    assert json.loads((hostile / "fw" / "design.json").read_text())["device"]["observer"][
        "w0"] == 140.0
    assert cli.main(["generate", "--out", "fw"]) == 0  # the next run removes the leftover
    assert not [p for p in hostile.iterdir() if p.name.startswith(".fw.virco-")]


@pytest.fixture
def records(hostile):
    """The example free response three ways: as recorded, its times in ms, scaled by 1e300."""
    rows = (ROOT / "examples" / "SN0042_free.csv").read_text().splitlines()
    t_x = [tuple(map(float, r.split(",")[:2])) for r in rows[1:]]
    (hostile / "free_ms.csv").write_text("t,x\n" + "".join(f"{t * 1e3!r},{x!r}\n"
                                                           for t, x in t_x))
    (hostile / "free_1e300.csv").write_text("t,x\n" + "".join(f"{t!r},{x * 1e300!r}\n"
                                                              for t, x in t_x))
    return hostile


@pytest.mark.parametrize("argv, needle", [
    (["identify", "--free-response", "free_ms.csv", "--mass", "8.1e-6", "--out", "d.toml"],
     "free_ms.csv: frames 1 s apart, 1e+03 times the device's sampling.Ts = 0.001 s (the "
     "camera's frame interval; at most 10 times more or less): are its times in ms?"),
    (["identify", "--free-response", "free_1e300.csv", "--mass", "8.1e-6", "--out", "d.toml"],
     "free_1e300.csv: identified plant.x_u = "),
    (["build", "--free-response", "free_ms.csv", "--mass", "8.1e-6", "--serial", "SN1",
      "--out", "b"], "are its times in ms?"),
])
def test_a_record_in_other_units_is_one_line_even_when_numpy_warns(records, capsys, argv,
                                                                   needle):
    before = snapshot(records)
    _, err = _one_line_exit_2(capsys, argv)
    assert needle in err and "Warning" not in err, err
    assert snapshot(records) == before


@pytest.mark.parametrize("setting, needle", [
    ("reseed_frames=500", "--set reseed_frames=500: faults.reseed_frames = 500, sampling.Ts = "
                          "0.001, faults.max_dropout = 0.2 breaks the rule: "
                          "faults.reseed_frames * sampling.Ts <= faults.max_dropout"),
    ("F_free=2e-6", "--set F_free=2e-6: safety.F_free = 2e-06, safety.F_max = 1e-06 breaks the "
                    "rule: safety.F_free <= safety.F_max"),
])
def test_implausible_combinations_of_keys_are_refused(hostile, capsys, setting, needle):
    out, err = _one_line_exit_2(capsys, ["generate", "--set", setting, "--out", "fw"])
    assert needle in err and out == "", err
    assert not (hostile / "fw").exists()


@pytest.mark.slow
def test_a_device_file_with_a_byte_order_mark_is_read(hostile, capsys):
    (hostile / "bom.toml").write_bytes(b"\xef\xbb\xbf" + (hostile / "dev.toml").read_bytes())
    assert cli.main(["generate", "--device", "bom.toml", "--out", "fw"]) == 0, \
        capsys.readouterr().err
    import json
    design = json.loads((hostile / "fw" / "design.json").read_text())
    assert design["device"]["name"] == "bom"


def test_a_build_of_a_device_file_whose_name_is_not_utf8_is_refused_first(hostile, capsys):
    name = os.fsdecode(b"caf\xe9.toml")
    (hostile / name).write_text(
        (hostile / "dev.toml").read_text().replace("[plant]", '[device]\nserial = "SN1"\n\n'
                                                   "[plant]", 1))
    out, err = _one_line_exit_2(capsys, ["build", "--device", name, "--out", "b"])
    assert "--device 'caf\\udce9.toml': the file's name is not UTF-8 text" in err, err
    assert out == "" and not (hostile / "b").exists()


def test_simulate_firmware_that_does_not_compile_is_one_line_naming_the_first_error(hostile,
                                                                                   capsys):
    import shutil
    bad = hostile / "bad"
    shutil.copytree(ROOT / "firmware_c" / "eggsense_table1", bad)
    c = bad / "virco.c"
    lines = c.read_text().splitlines(keepends=True)
    k = next(i for i, line in enumerate(lines) if line.startswith("virco_real_t virco_step("))
    lines[k] = lines[k].replace("virco_step(", "virco_step(int oops ")
    c.write_text("".join(lines))
    _, err = _one_line_exit_2(capsys, ["simulate", "--firmware", "bad"])
    assert err.startswith(f"virco simulate: error: --firmware bad: does not compile: "
                          f"bad/virco.c:{k + 1}:"), err
    assert " error: " in err and "more error" in err


def test_messages_print_plain_numbers_not_numpy_reprs(default_device):
    import numpy as np

    from virco.design.device import DeviceError
    for override in ({"K_m": np.float64(5.0)}, {"max_rejected": np.float64(2.5)},
                     {"i_retract": np.float64(3.0)}):
        with pytest.raises(DeviceError) as info:
            default_device.with_overrides(**override)
        message = str(info.value)
        assert "np." not in message and "float64" not in message, message
        assert f"= {float(next(iter(override.values())))!r}" in message, message


@pytest.mark.slow
def test_the_regeneration_command_in_the_headers_is_shell_quoted(hostile, capsys):
    import shlex
    name = "my dev's.toml"
    (hostile / name).write_text((hostile / "dev.toml").read_text())
    assert cli.main(["generate", "--device", name, "--set", "method=zoh", "--out", "fw"]) == 0
    capsys.readouterr()
    for header in ("virco.h", "virco.c"):
        lines = (hostile / "fw" / header).read_text().splitlines()
        k = next(i for i, line in enumerate(lines) if line.endswith("regenerate with"))
        command = lines[k + 1].removeprefix(" *   ")
        assert shlex.split(command) == ["virco", "generate", "--device", name, "--set",
                                        "method=zoh", "--out", "DIR"], command


@pytest.mark.parametrize("name", ["SN*bold*", "a`b``c", "`start", "x_[link](http://e.x)_",
                                  "# heading", "pipe|cell", "<b>html</b>", "back\\slash"])
def test_names_in_the_report_cannot_make_markdown(name):
    """CommonMark's rules, checked on what the report writes: an inline code span closes at the
    first backtick run as long as its opening one, so none may be inside; in text, every
    character with a meaning must be backslash-escaped (an odd run of backslashes before it)."""
    import re

    from virco.report import _code, _text
    code = _code(name)
    fence = re.match(r"`+", code).group()
    inner = code[len(fence):-len(fence)]
    assert code.endswith(fence) and fence not in re.findall(r"`+", inner)
    assert (inner[1:-1] if inner.startswith(" ") and inner.endswith(" ") else inner) == name
    text = _text(name)
    unescaped = re.findall(r"(?<!\\)(?:\\\\)*[`*_\[\]<>()#|!]", text)
    assert not unescaped, (text, unescaped)
    assert re.sub(r"\\(.)", r"\1", text) == name


@pytest.mark.slow
def test_a_full_disk_during_a_build_names_its_output(hostile, capsys, mounts):
    point = mounts("full", "size=16k")
    (hostile / "SN1.toml").write_text(
        (hostile / "dev.toml").read_text().replace("[plant]", '[device]\nserial = "SN1"\n\n'
                                                   "[plant]", 1))
    assert cli.main(["build", "--device", "SN1.toml", "--out", str(point / "b")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err == (f"virco build: error: --out {point / 'b'}: cannot write: No space left on "
                   f"device\n")
    assert list(point.iterdir()) == []
