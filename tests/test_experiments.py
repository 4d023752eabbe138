"""The experiments runner: trains what is missing, then writes the table from the runs."""
from __future__ import annotations

import json
import shutil

import pytest
from test_training import SMALL

from armnet_rl.lab import experiments as X


def test_runner_trains_missing_rows_and_tables_their_results(tmp_path, photo, monkeypatch):
    row = X.Row("tiny_ann", "paper_far_ann", "tiny far ANN", seeds=(0,), paper=(0.995, 1.6),
                overrides=("train.frames=160", *SMALL, *photo))
    other = X.Row("tiny_ann_b", "paper_far_ann", "second tiny row", seeds=(1,), overrides=row.overrides)
    same = X.Row("tiny_same", "paper_variable_ann", "reported from tiny_ann", seeds=(0,), same_as="tiny_ann")
    monkeypatch.setitem(X.SUITES, "tiny", [row, other, same])
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- results:tiny:start -->\nold\n<!-- results:tiny:end -->\noutro\n")
    out, res = tmp_path / "runs", tmp_path / "results"

    def run_main():
        return X.main(["tiny", f"out={out}", f"results={res}", f"readme={readme}", "jobs=2"])

    assert run_main() == 0
    ev_path = out / "tiny" / "tiny_ann" / "s0" / "eval.json"
    ev = json.loads(ev_path.read_text())
    assert ev["model"] == "ann" and ev["frames"] == 160 and (ev_path.parent / "commit.txt").is_file()
    assert json.loads((out / "tiny" / "tiny_ann_b" / "s1" / "eval.json").read_text())["seed"] == 1
    md = (res / "tiny.md").read_text()
    line = next(x for x in md.splitlines() if x.startswith("| tiny far ANN"))
    assert f"{ev['success_rate'] * 100:.2f}%" in line and f"{ev['mean_error_cm']:.2f}" in line and "99.5%, 1.6 cm" in line
    assert (res / "figures" / "tiny_tiny_ann_final_positions.png").is_file()
    # A same_as row trains nothing and reports the other row's runs.
    assert not (out / "tiny" / "tiny_same").exists()
    same_line = next(x for x in md.splitlines() if x.startswith("| reported from tiny_ann"))
    assert same_line.split("|")[5:7] == line.split("|")[5:7]
    assert (res / "figures" / "tiny_learning_curves.png").is_file()
    text = readme.read_text()
    assert "old" not in text and "| tiny far ANN" in text and text.startswith("intro") and text.endswith("outro\n")
    # A second call finds the result and trains nothing.
    mtime = ev_path.stat().st_mtime_ns
    assert run_main() == 0 and ev_path.stat().st_mtime_ns == mtime
    # A table of some rows only, in its own folder: the other rows are not in it.
    part = tmp_path / "part"
    assert X.main(["tiny", f"out={out}", f"results={part}", "only=tiny_ann_b", "only_table=true", "no_readme=true",
                   "table_only=true"]) == 0
    md = (part / "tiny.md").read_text()
    assert "| second tiny row" in md and "| tiny far ANN" not in md and "old" not in readme.read_text()
    # A seed beyond the row's own (here a copy of its run, relabelled), asked for by seeds=: in that table.
    extra = out / "tiny" / "tiny_ann_b" / "s4"
    shutil.copytree(out / "tiny" / "tiny_ann_b" / "s1", extra)
    (extra / "eval.json").write_text(json.dumps(json.loads((extra / "eval.json").read_text()) | {"seed": 4}))
    assert X.main(["tiny", f"out={out}", f"results={part}", "only=tiny_ann_b", "seeds=1,4", "only_table=true",
                   "no_readme=true", "table_only=true"]) == 0
    line = next(x for x in (part / "tiny.md").read_text().splitlines() if x.startswith("| second tiny row"))
    assert line.split("|")[2].strip() == "1, 4"


@pytest.mark.parametrize("argv, message", [
    (["paper", "only=nope", "dry_run=true"], "unknown row 'nope' of suite 'paper'"),
    (["papers"], "the suite is 'papers': expected one of general, nstep, panels, paper, sparsity, stop first"),
    ([], "the suite is missing"),
    (["paper", "--jobs", "2"], "argument '--jobs' is not valid: expected key=value"),
    (["paper", "seeds=0,x"], "seeds='0,x' is not valid: expected comma-separated integers"),
    (["paper", "ship=far_fixed_sd"], "ship='far_fixed_sd' is not valid: expected ROW,DEST"),
    (["paper", "only=far_fixed_sd", "only_table=true"], "only_table=true needs only=ROWS and no_readme=true"),
])
def test_bad_arguments_are_one_line_errors(capsys, argv, message):
    with pytest.raises(SystemExit) as exit_:
        X.main(argv)
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and message in err and err.count("\n") == 1, err


def test_the_held_out_panels_table_has_one_column_per_panel_and_names_the_training_panels():
    row = X.Row("mixed", "paper_far_ann", "mixed")
    one = {"success_rate": 0.9, "mean_error_cm": 2.0}
    runs = [{"seed": 0, "scene": "builtin-0", "success_rate": 0.995, "mean_error_cm": 1.8,
             "train_panels": ["plain-0", "plain-1", "plain-2", "hard-0"], "by_panel": {"plain-8": one, "hard-8": {**one, "success_rate": 0.05}}},
            {"seed": 1, "scene": "builtin-hard-0", "success_rate": 1.0, "mean_error_cm": 1.7, "by_panel": {"hard-9": one}}]
    lines = X.panels_table([{"row": row, "results": runs}]).splitlines()
    assert lines[0] == "| row | trained on | seed | own grid | plain-8 | hard-8 | hard-9 |"
    assert lines[2] == "| mixed | plain-0:3, hard-0 | 0 | 99.50%, 1.80 cm | 90.00%, 2.00 cm | 5.00%, 2.00 cm |  |"
    assert lines[3] == "| mixed | hard-0 | 1 | 100.00%, 1.70 cm |  |  | 90.00%, 2.00 cm |"
    assert X.panels_table([{"row": row, "results": [{"seed": 0}]}]) == ""


def test_the_decoys_recipe_names_its_panels_and_chooses_the_weights_on_the_first():
    # From panel 0 (every decoys row before the control): the run's own panel is the default, 0.
    assert X._decoys_band(128) == X._HELD_OUT + ("env.scene.style=decoys", "env.scene.panels=[decoys-0:128]",
                                                 "train.frames=200000", "env.augment=light_band", "env.augment_share=0.5")
    assert "env.scene.panels=[decoys_wide-0:64]" in X._decoys_band(64, "decoys_wide")
    # Another draw of the family: its first panel is the run's own, where the weights are chosen.
    other = X._decoys_band(128, first=128)
    assert "env.scene.panels=[decoys-128:256]" in other and "env.scene.seed=128" in other
    row = next(r for r in X.SUITES["panels"] if r.name == "ann_decoys128b_light_band_detour_near_200k")
    assert row.overrides == other + ("env.detour_cost=1.0", "env.near_starts=0.25")


def test_the_pareto_figure_draws_the_sigma_delta_runs_and_nothing_without_them(tmp_path):
    runs = [{"model": "sigma_delta", "seed": k, "synops_exact_per_decision": 1e5 * (k + 1), "success_rate": 0.99,
             "ann_macs_per_decision": 1_612_120} for k in range(2)]
    stats = [{"row": X.Row(f"r{i}", "robot_far", f"row {i}"), "results": runs} for i in range(12)]
    stats.append({"row": X.Row("ann", "paper_far_ann", "ann"), "results": [{"model": "ann", "seed": 0}]})
    path = X.pareto_figure(stats, tmp_path / "p.png")
    assert path == tmp_path / "p.png" and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # One legend entry per sigma-delta row with its seeds, each row its own colour and marker.
    ax = X._pareto(stats).axes[0]
    assert ax.get_legend_handles_labels()[1][:12] == [f"r{i} s0,1" for i in range(12)]
    points = ax.collections[:12]
    assert all(len(p.get_offsets()) == 2 for p in points)  # both seeds of each row, together
    styles = {(tuple(p.get_facecolor()[0]), p.get_paths()[0].vertices.tobytes()) for p in points}
    assert len(styles) == 12
    assert X.pareto_figure(stats[-1:], tmp_path / "none.png") is None and not (tmp_path / "none.png").exists()
