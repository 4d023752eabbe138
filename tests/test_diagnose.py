"""python -m armnet_rl.lab.diagnose: failing starts, why they fail, path optimality, the figure."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from armnet_rl.cli import exit_on_user_error
from armnet_rl.lab.diagnose import FAILURE_KINDS, failure_kind, loop_spread_cm, main as diagnose_main
from conftest import fails_in_process

ROOT = Path(__file__).resolve().parents[1]
NAN = [np.nan, np.nan]


def test_failure_kinds_tell_a_loop_from_wandering_and_leaving_the_panel():
    loop = np.array([[0, 0], [4, 0], [0, 0], [4, 0], NAN], float)  # back and forth: a revisit
    wander = np.array([[0, 0], [4, 0], [8, 0], [12, 0], NAN], float)
    assert failure_kind(loop, steps=3, max_steps=3) == "loop"
    assert failure_kind(wander, steps=3, max_steps=3) == "wander"
    assert failure_kind(wander, steps=2, max_steps=3) == "left_panel"  # ended before the limit, not centred


def test_loop_spread_is_how_much_nearer_the_target_the_loops_nearest_point_is():
    """Far in, then circling between two points 1.01 and 0.99 cm from the target (100 px/cm): the
    spread counts the cycle it ends in (0.02 cm), not the approach before it."""
    target = (0.0, 0.0)
    path = np.array([[900, 0], [500, 0], [101, 0]] + [[-99, 0], [101, 0]] * 10 + [NAN], float)
    assert loop_spread_cm(path, steps=22, target_px=target, px_per_cm=100.0) == pytest.approx(0.02)
    assert loop_spread_cm(path, steps=22, target_px=target, px_per_cm=100.0, last=21) == pytest.approx(5.0 - 0.99)


def test_diagnosis_of_a_shipped_policy(tmp_path, capsys):
    # In this process, as diagnose's __main__ runs it (through a new interpreter: the bad input below).
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        _diagnose_main([f"run={ROOT / 'pretrained' / 'far_ann'}", "eval.starts=48", f"out={tmp_path}", "max_paths=5"])
    assert exc.value.code == 0
    d = json.loads((tmp_path / "diagnosis.json").read_text())
    assert d["n_starts"] == 48 and (tmp_path / "diagnosis.png").stat().st_size > 10_000
    assert len(d["failing"]) == round((1 - d["success_rate"]) * 48)
    assert sum(d["failure_kinds"].values()) == len(d["failing"]) and set(d["failure_kinds"]) == set(FAILURE_KINDS)
    assert 0.0 <= d["first_move_closer"] <= 1.0 and 0.0 <= d["optimal_path_rate"] <= 1.0
    assert d["mean_excess_steps"] >= 0 and d["mean_steps"] >= d["mean_fewest_steps"] - d["mean_excess_steps"] - 1e-9
    # The shipped far ANN centres 99.5% of its grid (eval.json): its first moves mostly go the right way.
    assert d["first_move_closer"] > 0.9
    assert "centred of 48 starts" in capsys.readouterr().out


def test_bad_input_is_one_line_and_exit_2(capsys):
    r = subprocess.run([sys.executable, "-m", "armnet_rl.lab.diagnose", "run=pretrained/far_ann", "max_paths=-3"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "max_paths='-3' is not valid" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    # The others in this process, as diagnose's __main__ runs them.
    for argv, match in [(["run=/nonexistent/run"], "is not a directory"), ([], "missing run=PATH")]:
        fails_in_process(lambda: _diagnose_main(argv), match, capsys)


def _diagnose_main(argv):
    with exit_on_user_error():
        sys.exit(diagnose_main(argv))
