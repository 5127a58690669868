"""The user-error contract of ``irld-ros`` and the benchmark scripts.

Every flag of every subcommand is found by walking the parser that ``irld_ros.cli``
builds (so a new flag is covered without editing this file) and is fed bad values:
non-numbers, non-finite and negative numbers to numeric flags; ``'a,b'``, empty items
and negatives to list flags; paths that do not exist, or cannot be written, to path
flags.  Each must end in exit code 2 and one line on stderr, a sentence that names the
flag or the value, before the command's work starts (``run`` is replaced by a stub that
records being reached).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from irld_ros import cli
from irld_ros.commands import flags

ROOT = Path(__file__).resolve().parents[2]
BAG = ROOT / "bags" / "designed.mcap"
BENCHMARKS = ("bench_core", "bench_node", "bench_bags", "bench_fleet", "laplace_compare", "multigoal_study")


# ------------------------------------------------------------------ walking the parsers


def subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """Name -> parser of every subcommand of ``parser``."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def value_actions(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    """The actions of ``parser`` that take a value (not --help, --version, store_true ...)."""
    skip = (argparse._HelpAction, argparse._VersionAction, argparse._StoreConstAction, argparse._SubParsersAction)
    return [a for a in parser._actions if not isinstance(a, skip) and a.nargs != 0]


def bad_values(action: argparse.Action, tmp_path: Path) -> list[str]:
    """Values ``action`` must reject, by the kind of its type."""
    t = action.type
    a_file = tmp_path / "a_file.txt"
    a_file.write_text("not a directory\n")
    values: list[str] = []
    if isinstance(t, flags.Number):
        values = ["abc", "nan", "-1", "-0.5", "1,2"]
        values += ["1.5"] if t.integer else []
        values += [] if t.allow_inf else ["inf"]
    elif isinstance(t, flags.NumberList):
        values = ["a,b", "1,,2", ",", "", "-1", "1,nan"]
    elif isinstance(t, flags.NameList):
        values = ["a,b", f"{t.choices[0]},,{t.choices[0]}", ",", "", "-1"]
    elif isinstance(t, flags.InputPath):
        values = [str(tmp_path / "does-not-exist"), "x" * 5000]
    elif isinstance(t, flags.OutputPath):
        values = [str(a_file / "sub"), "x" * 5000]
        values += [str(tmp_path)] if t.is_file else []
        values += [] if t.parents else [str(tmp_path / "no-such-dir" / "x")]
    elif isinstance(t, flags.MapSpec):
        ragged = tmp_path / "ragged.yaml"
        ragged.write_text("tiles: [LLL, LL]\nlegend: {L: land}\nrewards: [[0,0,1],[0,0]]\n")
        values = ["no-such-map", str(tmp_path / "missing.yaml"), str(ragged), str(tmp_path), "x" * 5000]
    elif isinstance(t, flags.TopicName):
        values = ["a b", "1abc", "/"] + ([] if t.namespace else [""])
    elif isinstance(t, flags.Remapping):
        values = ["a", ":=b", "a:="]
    elif isinstance(t, flags.Parsed):
        values = list(t.bad)
    if action.choices is not None:
        values.append("not-a-choice")
    return values


def valid_value(action: argparse.Action, tmp_path: Path) -> str:
    """A value that a required argument accepts, to reach the flag under test."""
    if isinstance(action.type, flags.InputPath):
        return str(BAG)
    if isinstance(action.type, flags.OutputPath):
        return str(tmp_path / "valid-out.mcap")
    raise AssertionError(f"no valid value known for the required argument {action.dest!r}: add one to valid_value")


def argv_with(parser: argparse.ArgumentParser, action: argparse.Action, value: str, tmp_path: Path) -> list[str]:
    """Arguments for ``parser`` with ``action`` set to ``value`` and every other required argument valid."""
    argv: list[str] = []
    for other in value_actions(parser):
        if other.required:
            v = value if other is action else valid_value(other, tmp_path)
            argv += [v] if not other.option_strings else [f"{other.option_strings[0]}={v}"]
    if action.option_strings:
        argv.append(f"{action.option_strings[-1]}={value}")
    return argv


def cli_cases() -> list:
    """(subcommand, flag) of every value-taking flag of every subcommand."""
    return [
        pytest.param(name, action.dest, id=f"{name}-{action.dest}")
        for name, sub in subcommands(cli.build_parser()).items()
        for action in value_actions(sub)
    ]


def load_benchmark(name: str):
    """``benchmarks/NAME.py`` as a module."""
    spec = importlib.util.spec_from_file_location(f"_contract_{name}", ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def check_one_sentence(err: str, *, prog: str, action: argparse.Action, value: str) -> str | None:
    """Why ``err`` breaks the contract for ``action`` = ``value``, or None."""
    if "Traceback" in err:
        return f"a traceback: {err[-300:]!r}"
    if err.count("\n") != 1 or not err.endswith(".\n"):
        return f"not one line ending in a full stop: {err!r}"
    if not err.startswith(f"{prog}: error: "):
        return f"does not start with {prog + ': error: '!r}: {err!r}"
    names = [*action.option_strings, action.dest, action.metavar or action.dest]
    if not any(n in err for n in names) and value not in err:
        return f"names neither the flag nor the value {value!r}: {err!r}"
    return None


# ------------------------------------------------------------------ the tests


@pytest.fixture
def no_work(monkeypatch):
    """Replace every subcommand's ``run`` by a stub; the list says which were reached."""
    reached: list[str] = []
    for name in cli.COMMANDS:
        module = importlib.import_module(f"irld_ros.commands.{name}")
        monkeypatch.setattr(module, "run", lambda args, _name=name: reached.append(_name) or 0)
    return reached


@pytest.mark.parametrize("command, dest", cli_cases())
def test_every_bad_flag_value_is_one_sentence_and_exit_2(command, dest, no_work, capsys, tmp_path):
    sub = subcommands(cli.build_parser())[command]
    action = next(a for a in value_actions(sub) if a.dest == dest)
    values = bad_values(action, tmp_path)
    if not values:
        pytest.skip(f"{command} {dest}: a free-form string, no value is bad")
    failures = []
    for value in values:
        argv = [command, *argv_with(sub, action, value, tmp_path)]
        code = cli.main(argv)
        err = capsys.readouterr().err
        if no_work:
            why = "the command started its work"
        elif code != 2:
            why = f"exit code {code}, not 2"
        else:
            why = check_one_sentence(err, prog=sub.prog, action=action, value=value)
        if why:
            failures.append(f"irld-ros {' '.join(argv)[:300]}: {why[:500]}")
        no_work.clear()
    assert not failures, "\n".join(failures)


@pytest.mark.parametrize("command", cli.COMMANDS)
def test_the_defaults_pass_the_flag_types(command, no_work, tmp_path):
    """Every flag's default is valid, so only the flags given can fail."""
    name = command.replace("_", "-")
    sub = subcommands(cli.build_parser())[name]
    argv = [name]
    for action in value_actions(sub):
        if action.required:
            v = valid_value(action, tmp_path)
            argv += [v] if not action.option_strings else [f"{action.option_strings[0]}={v}"]
    assert cli.main(argv) == 0 and no_work == [command]


def test_every_typed_flag_declares_its_domain():
    """A numeric, list or path flag parses through irld_ros.commands.flags, never a bare int/float/Path."""
    untyped = []
    for name, sub in subcommands(cli.build_parser()).items():
        for action in value_actions(sub):
            comma = "comma-separated" in (action.help or "")
            if (
                (action.type is not None and not isinstance(action.type, flags.TYPES))
                or (comma and not isinstance(action.type, (flags.NumberList, flags.NameList)))
                or (isinstance(action.type, flags.Parsed) and not action.type.bad)
            ):
                untyped.append(f"irld-ros {name} {action.option_strings or action.dest}: type {action.type!r}")
    assert not untyped, "\n".join(untyped)


def test_fault_lines_rejects_a_rho_that_is_not_a_number_in_one_sentence():
    """The issue's example, as a user runs it: a separate process."""
    proc = subprocess.run([sys.executable, "-m", "irld_ros", "fault-lines", "--rhos", "a"], capture_output=True, text=True, check=False)
    assert proc.returncode == 2
    assert proc.stderr == "irld-ros fault-lines: error: argument --rhos: rho 'a' is not a number.\n"


def test_unknown_arguments_and_no_command_are_one_sentence(capsys):
    assert cli.main(["experiment", "--no-such-flag"]) == 2
    assert capsys.readouterr().err == "irld-ros experiment: error: unrecognized arguments: --no-such-flag.\n"
    assert cli.main([]) == 2
    assert capsys.readouterr().err == "irld-ros: error: the following arguments are required: COMMAND.\n"
    assert cli.main(["--help"]) == 0


@pytest.mark.parametrize(
    "argv, message",
    [
        (["simulate", "--episode-gap", "0.5", "--sample-rate", "2"], "episode gap 0.5 s must exceed"),
        (["fault-lines", "--scale", "11"], "scale must be in (0, 10], got 11.0"),
    ],
)
def test_settings_checked_together_fail_before_the_work(argv, message, tmp_path, capsys):
    """Rules over several flags live in the settings' validate, which the command calls first."""
    out = tmp_path / "out"
    assert cli.main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"irld-ros {argv[0]}: error: {message}") and err.count("\n") == 1 and err.endswith(".\n")
    assert not out.exists()


def test_a_file_that_cannot_be_written_is_one_sentence(tmp_path, capsys):
    """An OSError while the command runs (here: a directory where a figure goes) is one sentence."""
    (tmp_path / "fig" / "dynamics.png").mkdir(parents=True)
    assert cli.main(["estimate", str(BAG), "--method", "mle", "--figures", str(tmp_path / "fig")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("irld-ros estimate: error: cannot use ") and err.count("\n") == 1 and "dynamics.png" in err


# ------------------------------------------------------------------ benchmarks


@pytest.mark.parametrize("name", BENCHMARKS)
def test_every_bad_benchmark_flag_value_is_one_sentence_and_exit_2(name, capsys, tmp_path):
    module = load_benchmark(name)
    parser = module.build_parser()
    failures = []
    for action in value_actions(parser):
        assert action.type is None or isinstance(action.type, flags.TYPES), f"{name} {action.dest}: type {action.type!r}"
        for value in bad_values(action, tmp_path):
            argv = argv_with(parser, action, value, tmp_path)
            with pytest.raises(SystemExit) as exit_info:  # parse_args, before any work
                module.main(argv)
            err = capsys.readouterr().err
            if exit_info.value.code != 2:
                why = f"exit code {exit_info.value.code}, not 2"
            else:
                why = check_one_sentence(err, prog=parser.prog, action=action, value=value)
            if why:
                failures.append(f"{name} {' '.join(argv)[:300]}: {why[:500]}")
    assert not failures, "\n".join(failures)


def test_bench_core_writes_its_report_beside_an_out_outside_the_repository(tmp_path):
    bench_core = load_benchmark("bench_core")
    out = tmp_path / "elsewhere" / "core.json"
    paths = bench_core.report_paths(out, quick=False)
    assert paths.json == out and paths.figure == out.parent / "scaling.png" and paths.results_md == out.parent / "RESULTS.md"
    assert bench_core.shown(out) == str(out)
    default = bench_core.report_paths(None, quick=False)
    assert default.figure == ROOT / "benchmarks" / "results" / "scaling.png" and default.results_md == ROOT / "benchmarks" / "RESULTS.md"
    assert bench_core.shown(default.json) == "benchmarks/results/core.json"


def test_calibrate_takes_any_tracker_class_of_the_pattern_and_names_a_bad_one():
    from irld_ros.experiments.tracker_inputs import TrackerInput

    parse = flags.NameList(("exact",), "tracker input", pattern=TrackerInput.parse)
    assert parse("exact, rate-40-noise-0.3,goals-4-candidates") == ("exact", "rate-40-noise-0.3", "goals-4-candidates")
    with pytest.raises(argparse.ArgumentTypeError, match=r"tracker rate must be a multiple of 2 Hz up to 60 Hz, got '15'"):
        parse("rate-15")
    with pytest.raises(argparse.ArgumentTypeError, match=r"goals-<2..5>"):
        parse("goals-9")
