"""The research tools' key=value arguments (Hydra's grammar): types, choices, minimums, lists, --help."""
from __future__ import annotations

import re

import pytest

from armnet_rl.lab.bench.__main__ import COMMANDS, main as bench_main
from armnet_rl.lab.options import Option, parse
from armnet_rl.errors import ConfigError

OPTIONS = {"frames": Option(100, "frames", minimum=1), "rate": Option(0.5), "name": Option("a", choices=("a", "b")),
           "only": Option(None, kind=list, choices=("x", "y")), "out": Option(None, kind=str)}


def test_values_are_typed_and_defaults_fill_the_rest():
    args = parse("bench t", ["frames=7", "rate=2", "only=y,x", "out=/tmp/f"], OPTIONS)
    assert (args.frames, args.rate, args.name, args.only, args.out) == (7, 2.0, "a", ["y", "x"], "/tmp/f")
    assert isinstance(args.frames, int) and isinstance(args.rate, float)
    assert vars(parse("bench t", [], OPTIONS)) == {"frames": 100, "rate": 0.5, "name": "a", "only": None, "out": None}


def test_values_follow_hydras_grammar():
    # The grammar train.py and evaluate.py take: [a,b] lists, quoting, null; a,b is the list too.
    assert parse("bench t", ["only=[y,x]"], OPTIONS).only == parse("bench t", ["only=y,x"], OPTIONS).only == ["y", "x"]
    assert parse("bench t", ["out='a b'"], OPTIONS).out == "a b"
    assert parse("bench t", ["out=1.50"], OPTIONS).out == "1.50"  # a string keeps what was typed
    assert parse("bench t", ["out=null"], OPTIONS).out is None


@pytest.mark.parametrize("argv, message", [
    (["frames=x"], "frames='x' is not valid: expected an integer"),
    (["frames=0"], "frames=0 is not valid: expected a number >= 1"),
    (["name=c"], "name='c' is not valid: expected one of a, b"),
    (["only=x,z"], "only='x,z' is not valid: expected each item one of x, y"),
    (["--frames", "3"], "argument '--frames' is not valid: expected key=value"),
    (["speed=3"], "argument 'speed=3' is not valid: expected key=value with key one of frames, rate, name, only, out"),
    (["frames=1", "frames=2"], "frames= is given twice"),
    (["frames=1,2"], "frames='1,2' is not valid: expected one value"),  # Hydra's sweep syntax: one run here
    (["+frames=3"], "argument '+frames=3' is not valid: expected key=value"),
    (["~frames"], "argument '~frames' is not valid: expected key=value"),
    (["frames=[1]"], "frames='[1]' is not valid: expected an integer"),
    (["rate=fast"], "rate='fast' is not valid: expected a number"),
])
def test_bad_arguments_are_one_line_errors(argv, message):
    with pytest.raises(ConfigError, match="^" + re.escape("bench t: " + message)):
        parse("bench t", argv, OPTIONS)


def test_help_lists_every_option_with_its_default(capsys):
    with pytest.raises(SystemExit) as exit_:
        parse("bench t", ["--help"], OPTIONS)
    out = capsys.readouterr().out
    assert exit_.value.code == 0 and out.startswith("usage: bench t [frames=...]")
    assert "frames=100" in out and "name=a" in out and "one of a|b" in out


def test_bench_help_lists_every_benchmark(capsys):
    assert bench_main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(f"\n  {c} " in out for c in COMMANDS) and "frames/s of the training loop" in out
    assert bench_main(["gpu"]) == 2 and "must be one of" in capsys.readouterr().err
