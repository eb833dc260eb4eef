"""The results page: regenerated from the committed snapshot it is exactly the committed page;
collect reads evaluation and training folders."""

import json
from pathlib import Path

import pytest

from tas_sb3.cli import main
from tas_sb3.report import _analogue, collect, render

ROOT = Path(__file__).resolve().parents[1]


def test_committed_results_page_is_what_tas_sb3_report_writes(tmp_path):
    out = tmp_path / "results.md"
    notes = ROOT / "results" / "notes.md"
    text = render(ROOT / "results" / "cells.json", out, tmp_path / "figures",
                  notes.read_text() if notes.exists() else "")
    assert text == (ROOT / "docs" / "results.md").read_text()


def test_collect_reads_an_evaluation_and_a_training_run(tmp_path):
    ev = tmp_path / "ev"
    assert main(["eval", "--policy", "pusht-keypoints-mlp", "--executors", "open-loop",
                 "--episodes", "2", "--n-envs", "2", "--seed", "7", "--out", str(ev)]) == 0
    run = tmp_path / "run"
    run.mkdir()
    (run / "learning_curve.csv").write_text(
        "env_steps,updates,decisions,wall_time_s,rolling_success,eval_success,eval_ci_low,"
        "eval_ci_high\n100,1,100,1.5,0.1,,,\n200,2,200,3.0,0.2,0.5,0.2,0.8\n")
    (run / "command.txt").write_text("tas-sb3 train --name run\n")
    manifest = tmp_path / "manifest.json"
    manifest.write_text(json.dumps([
        {"table": "pusht", "col": "MLP", "row": "Vanilla-O", "eval": str(ev),
         "executor": "open-loop"},
        {"table": "pusht", "col": "MLP", "row": "TAS", "eval": str(ev), "executor": "open-loop",
         "train": str(run)}]))
    cells = collect(manifest, tmp_path / "cells.json")
    assert cells[0]["summary"]["base_seed"] == 7 and cells[0]["summary"]["n_episodes"] == 2
    assert cells[0]["eval_command"].startswith("tas-sb3 eval --policy pusht-keypoints-mlp")
    assert cells[1]["training"]["env_steps"] == 200
    assert cells[1]["training"]["curve"] == [{"env_steps": 200, "eval_success": 0.5,
                                              "ci_low": 0.2, "ci_high": 0.8}]
    text = render(tmp_path / "cells.json", tmp_path / "r.md", tmp_path / "fig")
    assert "| TAS |" in text and "| 200 | 0 min | 88.2% | 0.921 |" in text
    assert (tmp_path / "fig" / "pusht-tas-curves.png").is_file()
    # Its folder gone, a cell keeps the snapshot's measurements and takes the manifest's note.
    entries = json.loads(manifest.read_text())
    entries[0].update(eval=str(tmp_path / "gone"), note="re-described")
    manifest.write_text(json.dumps(entries))
    kept = collect(manifest, tmp_path / "cells.json")
    assert kept[0]["note"] == "re-described" and kept[0]["summary"] == cells[0]["summary"]
    # A resumed evaluation's parts are all named, in order.
    (ev / "command.txt").write_text("tas-sb3 eval --episodes 2\ntas-sb3 eval --episodes 4 "
                                    "--resume\n")
    entries[0]["eval"] = str(ev)
    manifest.write_text(json.dumps(entries))
    collect(manifest, tmp_path / "cells.json")
    text = render(tmp_path / "cells.json", tmp_path / "r.md", tmp_path / "fig")
    assert ("- evaluated by `tas-sb3 eval --episodes 2`, extended by `tas-sb3 eval --episodes 4 "
            "--resume`") in text
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"table": "pusht", "col": "MLP", "row": "EMA",
                                "eval": str(tmp_path / "nowhere"), "executor": "ema"}]))
    with pytest.raises(FileNotFoundError, match="pusht/MLP/EMA"):
        collect(bad, tmp_path / "cells2.json")


def test_mujoco_titles_name_the_furniturebench_task_and_where_the_paper_has_no_noise():
    assert _analogue("peg-insertion, MLP") == "One Leg analogue"
    assert _analogue("peg-and-cap-noisy, DP") == "Lamp Noise analogue"
    assert "the paper adds noise to One Leg and Lamp only" in _analogue("two-pegs-noisy, MLP")
