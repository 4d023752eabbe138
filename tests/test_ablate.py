"""python -m armnet_rl.lab.ablate: a policy on a hard panel with each of its edits left out."""
import json
import sys

from armnet_rl.cli import exit_on_user_error
from armnet_rl.lab import ablate
from armnet_rl.lab.ablate import main as ablate_main
from armnet_rl.panel_drawing import HARD_EDITS
from conftest import fails_in_process


def test_ablation_of_a_shipped_policy_on_a_hard_panel(tmp_path, monkeypatch, capsys):
    # Two of the eight variants (each draws a panel at 100 px/cm, 5 s), at 20 px/cm, 16 starts, in this process.
    monkeypatch.setattr(ablate, "VARIANTS", {"hard": ((), HARD_EDITS)})
    assert ablate_main(["run=pretrained/far_ann", "panel=hard-9", "eval.starts=16", "env.scene.px_per_cm=20",
                        f"out={tmp_path}"]) == 0
    d = json.loads((tmp_path / "ablation_hard-9.json").read_text())
    assert [v["without"] for v in d["variants"]] == [[], list(HARD_EDITS)] and d["panel"] == "hard-9"
    assert all(v["n_starts"] == 16 and 0 <= v["success_rate"] <= 1 and v["mean_error_cm"] > 0 for v in d["variants"])
    # A policy trained on the plain panel 0 alone: the hard panel's edits cost it (1 of 16 against 8 of 16).
    assert d["variants"][1]["success_rate"] > d["variants"][0]["success_rate"] + 0.2
    out = capsys.readouterr().out
    assert "without nothing" in out and "ablation_hard-9.json" in out


def test_bad_input_is_one_line_and_exit_2(capsys):
    for argv, match in [(["run=pretrained/far_ann", "panel=plain-3"], "panel='plain-3' has no edits to leave out: expected hard-SEED, decoys-SEED or decoys_wide-SEED"),
                        (["run=pretrained/far_ann"], "missing panel=hard-SEED"),
                        (["panel=hard-9"], "missing run=PATH"),
                        (["run=/nonexistent/run", "panel=hard-9"], "is not a directory")]:
        fails_in_process(lambda: _ablate_main(argv), match, capsys)


def _ablate_main(argv):
    with exit_on_user_error():
        sys.exit(ablate_main(argv))
