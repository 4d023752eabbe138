"""The benchmarks' key=value arguments: types, choices, minimums, lists, --help."""
from __future__ import annotations

import pytest

from armnet_rl.lab.bench.options import Option, parse
from armnet_rl.errors import ConfigError

OPTIONS = {"frames": Option(100, "frames", minimum=1), "rate": Option(0.5), "name": Option("a", choices=("a", "b")),
           "only": Option(None, kind=list, choices=("x", "y")), "out": Option(None, kind=str)}


def test_values_are_typed_and_defaults_fill_the_rest():
    args = parse("bench t", ["frames=7", "rate=2", "only=y,x", "out=/tmp/f"], OPTIONS)
    assert (args.frames, args.rate, args.name, args.only, args.out) == (7, 2.0, "a", ["y", "x"], "/tmp/f")
    assert isinstance(args.frames, int) and isinstance(args.rate, float)
    assert vars(parse("bench t", [], OPTIONS)) == {"frames": 100, "rate": 0.5, "name": "a", "only": None, "out": None}


@pytest.mark.parametrize("argv, message", [
    (["frames=x"], "frames='x' is not valid: expected an integer"),
    (["frames=0"], "frames=0 is not valid: expected a number >= 1"),
    (["name=c"], "name='c' is not valid: expected one of a, b"),
    (["only=x,z"], "only='x,z' is not valid: expected each item one of x, y"),
    (["--frames", "3"], "argument '--frames' is not valid: expected key=value"),
    (["speed=3"], "argument 'speed=3' is not valid: expected key=value with key one of frames, rate, name, only, out"),
    (["frames=1", "frames=2"], "frames= is given twice"),
])
def test_bad_arguments_are_one_line_errors(argv, message):
    with pytest.raises(ConfigError, match="^bench t: " + message.replace("(", r"\(").replace(")", r"\)")):
        parse("bench t", argv, OPTIONS)


def test_help_lists_every_option_with_its_default(capsys):
    with pytest.raises(SystemExit) as exit_:
        parse("bench t", ["--help"], OPTIONS)
    out = capsys.readouterr().out
    assert exit_.value.code == 0 and out.startswith("usage: bench t [frames=...]")
    assert "frames=100" in out and "name=a" in out and "one of a|b" in out
