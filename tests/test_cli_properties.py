"""Property test of the command line: for random malformed option values, every command either
works or refuses with one line and exit code 2 - never a traceback, never an internal error,
never a file changed outside its output."""

from __future__ import annotations

import hashlib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scenarios.cli import main

BAD_NUMBERS = st.sampled_from(
    [
        "nan",
        "inf",
        "-inf",
        "-1",
        "0",
        "1e400",
        "1e9",
        "abc",
        "",
        "0x10",
        "1,5",
        "--",
        "3.5",
        "2",
        "-0.0",
        "1e-9",
    ]
)

COMMANDS = [
    ("predict", ["--horizon"]),
    ("predict", ["--every"]),
    ("predict", ["--confidence"]),
    ("predict", ["--state", "-3.5", "-10", "{}", "1.57"]),
    ("predict", ["--imm-set"]),
    ("predict", ["--map"]),
    ("map", ["check", "paper_intersection", "--min-speed"]),
    ("map", ["learn", "--csv", "absent.csv", "--cell"]),
    ("map", ["learn", "--max-lines"]),
    ("evaluate", ["--stride"]),
    ("evaluate", ["--max-starts-rl"]),
    ("evaluate", ["--horizons"]),
    ("compare", ["--samples"]),
    ("compare", ["--alpha"]),
    ("demo", ["--every"]),
    ("demo", ["--seed"]),
    ("scenario", ["sweep", "--seeds"]),
]


def _snapshot(folder):
    return {
        p.relative_to(folder): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(COMMANDS), BAD_NUMBERS)
def test_random_bad_option_values_are_refused_cleanly(tmp_path, capsys, monkeypatch, command, value):
    name, parts = command
    if "{}" in parts:
        argv = [name] + [p.format(value) if p == "{}" else p for p in parts]
    else:
        argv = [name, *parts, value]
    heavy = name in ("demo", "compare", "evaluate", "scenario")
    if heavy:
        argv += ["--out", str(tmp_path / "out_dir" / "x"), "--help-never"]  # never runs the work
    guard = tmp_path / "guard"
    guard.mkdir(exist_ok=True)
    (guard / "keep.txt").write_text("untouched")
    before = _snapshot(guard)
    monkeypatch.chdir(tmp_path)
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse: a bad value or an unknown option
        rc = exc.code
    err = capsys.readouterr().err
    assert rc in (0, 2), (argv, rc, err)
    assert "Traceback" not in err and "internal error" not in err, (argv, err)
    assert rc == 0 or err.strip(), argv
    if heavy:  # the value is refused by its option's parser, or accepted (then the unknown flag)
        option = [p for p in parts if p.startswith("--")][-1]
        assert rc == 2 and (f"argument {option}:" in err or "unrecognized arguments: --help-never" in err), (
            argv,
            err,
        )
    assert _snapshot(guard) == before


@pytest.mark.parametrize("argv", [["map"], ["scenario"], ["map", "draw"]])
def test_incomplete_commands_print_help_or_usage_with_exit_2(argv, capsys):
    try:
        rc = main(argv)
    except SystemExit as exc:
        rc = exc.code
    captured = capsys.readouterr()
    assert rc == 2 and "usage: pedmpc" in captured.out + captured.err
