"""One name for one thing on the command line: the options' spellings, their old spellings kept
as hidden aliases, the help texts' figures against the code they describe, and the bundled
devices named by name."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from virco.cli import COMMANDS, build_parser, main
from virco.design.device import default_device_path, load_device
from virco.harness.runners.target import BUDGET


def virco(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "virco", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd)


def help_of(command: str) -> str:
    parser = build_parser(command)
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    return sub.format_help()


def options_of(command: str) -> set[str]:
    parser = build_parser(command)
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    return {o for a in sub._actions for o in a.option_strings}


#: Old spellings and the options they stand for: accepted, never shown.
ALIASES = [("cross", "--folder", "--firmware"), ("cross", "--report", "--json"),
           ("tune", "--K_i", "--k-i"), ("identify", "--x_u", "--x-u"),
           ("build", "--x_u", "--x-u")]


@pytest.mark.parametrize("command,old,new", ALIASES)
def test_old_spellings_work_but_are_not_shown(command, old, new):
    text = help_of(command)
    assert new in text
    assert old not in text
    assert old in options_of(command)  # still parsed
    parser = build_parser(command)
    required = {"identify": ["--free-response", "F.csv", "--mass", "8e-6", "--out", "D.toml"],
                "build": ["--out", "DIR"]}.get(command, [])
    words = [command, *required, old, "DIR" if command == "cross" else "1e-5"]
    args, _ = parser.parse_known_args(words)
    dest = {"--firmware": "firmware", "--json": "json", "--k-i": "K_i", "--x-u": "x_u"}[new]
    got = getattr(args, dest)
    assert got == ("DIR" if command == "cross" else (1e-5 if command != "tune" else "1e-5"))


def test_option_names_have_no_underscores():
    for command in COMMANDS:
        shown = [a for a in _shown_actions(command) for o in a.option_strings if "_" in o]
        assert shown == [], command


def _shown_actions(command):
    import argparse

    parser = build_parser(command)
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    return [a for a in sub._actions if a.help != argparse.SUPPRESS]


def test_every_reporting_command_offers_json():
    for command in ("generate", "simulate", "sweep", "tune", "identify", "build", "verify",
                    "cross"):
        assert "--json" in options_of(command), command


def test_the_docs_use_no_old_spelling():
    """A hidden alias is for scripts already written: no page teaches it."""
    root = Path(__file__).resolve().parents[1]
    pages = [root / "README.md", root / "examples" / "README.md",
             *sorted((root / "docs").glob("*.md"))]
    for page in pages:
        text = page.read_text(encoding="utf-8")
        for _, old, _ in ALIASES:
            assert not re.search(rf"{re.escape(old)}(?![\w-])", text), (page.name, old)


def test_help_texts_cite_no_source_file():
    """From a wheel the sources are not where a checkout has them: the help names modules."""
    for command in COMMANDS:
        assert not re.search(r"[\w/]+\.py\b", help_of(command)), command


def test_one_help_for_the_device_option():
    from virco.commands.device_options import device_help

    for command in ("generate", "simulate", "sweep", "tune"):
        assert " ".join(device_help().split()) in " ".join(help_of(command).split()), command


def test_sweep_help_states_the_ranges_it_draws():
    from virco.harness.experiments.monte_carlo import Ranges
    from virco.harness.experiments.scenarios import LOST_DISTANCE

    text = " ".join(help_of("sweep").split())
    r = Ranges()
    assert f"stiffness {r.stiffness[0]:g}-{r.stiffness[1]:g} N/m" in text
    assert f"relaxation time {r.tau[0]:g}-{r.tau[1]:g} s" in text
    assert f"camera noise {r.noise_rms[0] * 1e6:g}-{r.noise_rms[1] * 1e6:g} µm RMS" in text
    assert f"a tracking error beyond {LOST_DISTANCE * 1e6:g} µm" in text


def test_simulate_help_states_the_envelopes_durations():
    import inspect

    from virco.harness.experiments.envelope import DURATIONS, false_alarm_matrix

    text = " ".join(help_of("simulate").split())
    assert f"dropouts ({min(DURATIONS) * 1e3:g} ms to {max(DURATIONS):g} s)" in text
    quiet = inspect.signature(false_alarm_matrix).parameters["duration"].default
    assert f"and {quiet:g} s runs without a fault for false alarms" in text


def test_an_error_names_the_option_as_typed(capsys):
    assert main(["tune", "--K_i", "nan"]) == 2
    assert "--K_i 'nan'" in capsys.readouterr().err
    assert main(["tune", "--k-i", "nan"]) == 2
    assert "--k-i 'nan'" in capsys.readouterr().err


def test_a_missing_required_option_with_an_alias_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["cross"])
    assert exc.value.code == 2
    assert "required: --firmware" in capsys.readouterr().err


def test_cross_help_states_the_budget_the_cross_build_applies():
    text = " ".join(help_of("cross").split())
    assert f"<= {BUDGET['flash']} B flash" in text
    assert f"<= {BUDGET['state']} B RAM" in text
    assert f"virco_step <= {BUDGET['step_stack']} B stack" in text
    assert "KiB" not in text


def test_the_firmware_doc_states_the_budget_the_cross_build_applies():
    page = (Path(__file__).resolve().parents[1] / "docs" / "firmware.md").read_text(
        encoding="utf-8")
    text = " ".join(page.split())
    m = re.search(r"\(flash ≤ (\d+) KiB, state ≤ (\d+) B, stack ≤ (\d+) B\)", text)
    assert m, "docs/firmware.md no longer states the Cortex-M4F budget"
    assert (int(m[1]) * 1024, int(m[2]), int(m[3])) == (
        BUDGET["flash"], BUDGET["state"], BUDGET["step_stack"])


def test_help_texts_are_plain_text():
    texts = [build_parser().format_help()] + [help_of(c) for c in COMMANDS]
    for text in texts:
        assert not re.search(r":(mod|func|class|data|meth):|``", text), text[:200]


def test_simulate_help_lists_every_scenario_and_no_checkout_path():
    from virco.harness.experiments.scenarios import SCENARIOS

    text = help_of("simulate")
    description = text.split("options:")[0]
    for name in SCENARIOS:
        assert re.search(rf"^  {re.escape(name)} ", description, re.M), name
    assert not re.search(r"\b(harness|design|codegen|virco)/\w+\.py", text)


def test_stiffness_lists_are_given_alike():
    """tune and simulate read the same spellings: comma-separated or repeated."""
    for command in ("tune", "simulate"):
        parser = build_parser(command)
        a, _ = parser.parse_known_args([command, "--stiffness", "0.006,0.02",
                                        "--stiffness", "0.05"])
        values = a.stiffness if command == "simulate" else \
            [float(v) for v in ",".join(a.stiffness).split(",")]
        assert values == [0.006, 0.02, 0.05], command


@pytest.mark.slow
def test_pid_runs_print_no_w0():
    r = virco("simulate", "--controller", "pid", "--stiffness", "0.02")
    assert r.returncode == 0, r.stderr
    head = r.stdout.splitlines()[0]
    assert "w0" not in head and "camera noise 0.05 µm RMS" in head
    r = virco("simulate", "--stiffness", "0.02")
    assert "w0 = 140.0 rad/s" in r.stdout.splitlines()[0]


@pytest.mark.slow
def test_generate_writes_micrometres_with_the_micro_sign(tmp_path):
    r = virco("generate", "--out", tmp_path / "out")
    assert r.returncode == 0, r.stderr
    assert "µm" in r.stdout
    assert not re.search(r"\bum\b", r.stdout), r.stdout


@pytest.mark.slow
def test_a_bundled_device_is_named_by_name(tmp_path, capsys):
    assert main(["device", "list"]) == 0
    assert "eggsense_table1" in capsys.readouterr().out
    out = tmp_path / "mine.toml"
    assert main(["device", "export", "eggsense_table1", str(out)]) == 0
    assert out.read_bytes() == default_device_path().read_bytes()
    assert load_device(out).values == load_device(default_device_path()).values
    assert main(["device", "export", "no_such_device", str(tmp_path / "x.toml")]) == 2
    err = capsys.readouterr().err
    assert "'no_such_device'" in err and "eggsense_table1" in err
    assert not (tmp_path / "x.toml").exists()
    # Written by someone else: not replaced.
    other = tmp_path / "other.toml"
    other.write_text("# mine\n")
    assert main(["device", "export", "eggsense_table1", str(other)]) == 2
    assert other.read_text() == "# mine\n"
    # --device NAME wherever a device file is taken.
    a = main(["generate", "--device", "eggsense_table1", "--out", str(tmp_path / "a")])
    b = main(["generate", "--device", str(default_device_path()), "--out", str(tmp_path / "b")])
    assert a == b == 0
    import json

    docs = [json.loads((tmp_path / f / "design.json").read_text()) for f in ("a", "b")]
    assert docs[0]["device"] == docs[1]["device"]
    assert docs[0]["parameter_table"] == docs[1]["parameter_table"]


def test_simulate_help_gives_the_defaults_the_scenarios_run():
    """The defaults --help states for --stiffness and --hold are the scenarios' own, and its
    description of load-unload is the test's."""
    import inspect

    from virco.commands import simulate as cmd
    from virco.harness.experiments import scenarios

    def default(function, name):
        return inspect.signature(function).parameters[name].default

    assert default(scenarios.stiffness_sweep, "stiffnesses") == cmd.SWEEP_STIFFNESSES
    for name in ("load_unload_test", "force_indentation", "contact_loss", "camera_faults"):
        assert default(getattr(scenarios, name), "K_Oo") == cmd.SINGLE_STIFFNESS, name
    for name in ("load_unload_test", "contact_loss"):
        assert default(getattr(scenarios, name), "hold") == cmd.DEFAULT_HOLD, name
    assert default(scenarios.free_response, "hold") == cmd.FREE_RESPONSE_HOLD
    text = " ".join(help_of("simulate").split())
    lu = scenarios.load_unload_test
    assert (f"{default(lu, 'approach') * 1e6:g} µm before an oocyte, loaded "
            f"{default(lu, 'depth') * 1e6:g} µm over {default(lu, 'ramp_time'):g} s") in text
    assert f"instead of {default(lu, 'approach') * 1e6:g} µm before it" in text
    assert f"(default {cmd.DEFAULT_HOLD:g}; for free" in text
    assert f"the free indenter, default {cmd.FREE_RESPONSE_HOLD:g})" in text


def test_tune_identify_and_sweep_help_figures_are_the_codes():
    import inspect

    from virco.design.convergence import convergence_time
    from virco.design.estimate import CONFIDENCE
    from virco.harness.experiments.monte_carlo import Ranges
    from virco.harness.world.camera import Camera

    tol = inspect.signature(convergence_time).parameters["tol"].default
    assert f"({tol * 100:g} % settling of I_hat" in " ".join(help_of("tune").split())
    assert f"with its {CONFIDENCE * 100:g} % confidence interval" in \
        " ".join(help_of("identify").split())
    pixel = inspect.signature(Camera).parameters["pixel"].default
    assert Ranges().noise_rms[1] / pixel == pytest.approx(1 / 5)
    assert f"(up to a fifth of the {pixel * 1e6:g} µm pixel)" in " ".join(help_of("sweep").split())
