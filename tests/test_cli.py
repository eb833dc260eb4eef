"""The ``tas-sb3`` entry point."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from tas_sb3 import load_chunking_policy
from tas_sb3.chunking import MinMaxNormalizer
from tas_sb3.cli import main


def test_help_lists_commands(capsys):
    try:
        main(["--help"])
    except SystemExit as exc:
        assert exc.code == 0
    out = capsys.readouterr().out
    assert "tas-sb3" in out and "COMMAND" in out


def test_console_script_runs():
    proc = subprocess.run([sys.executable, "-m", "tas_sb3.cli", "--help"], capture_output=True,
                          text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "usage: tas-sb3" in proc.stdout


def test_eval_prints_one_table_for_all_baselines_and_tas(tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(["eval", "--selector", "pusht-keypoints-mlp-tas", "--executors", "open-loop",
                 "closed-loop", "ema", "tas", "tas-sample", "--episodes", "2", "--n-envs", "2",
                 "--out", str(out)]) == 0
    rows = json.loads((out / "summary.json").read_text())
    assert [r["name"] for r in rows] == ["open-loop", "closed-loop", "ema", "tas", "tas-sample"]
    assert all(r["n_episodes"] == 2 for r in rows)
    md = (out / "summary.md").read_text()
    assert "pusht-keypoints-mlp on pusht-keypoints" in md and md.count("\n| ") == 6
    assert (out / "tas" / "episodes.json").is_file()
    assert "Vanilla" not in capsys.readouterr().err


def test_eval_runs_the_selector_over_the_given_base(tmp_path):
    torch.manual_seed(0)
    base = load_chunking_policy("pusht-keypoints-mlp")
    with torch.no_grad():
        for param in base.parameters():
            param.add_(0.05 * torch.randn_like(param))
    base.save(tmp_path / "other", {"task": "pusht-keypoints"})
    args = ["eval", "--selector", "pusht-keypoints-mlp-tas", "--executors", "tas",
            "--episodes", "1", "--n-envs", "1"]

    def trace(out: str) -> list[float]:
        return json.loads((tmp_path / out / "tas" / "episodes.json").read_text())[0]["trace"]

    assert main([*args, "--out", str(tmp_path / "own")]) == 0
    assert main([*args, "--policy", "pusht-keypoints-mlp", "--out", str(tmp_path / "named")]) == 0
    assert main([*args, "--policy", str(tmp_path / "other"), "--out", str(tmp_path / "ev")]) == 0
    assert trace("named") == trace("own")
    assert trace("ev") != trace("own")      # the selector chose among the other base's actions
    # A base that normalizes actions differently would feed the selector other units.
    base.action_normalizer = MinMaxNormalizer(np.zeros(2), np.full(2, 600.0))
    base.save(tmp_path / "units", {"task": "pusht-keypoints"})
    with pytest.raises(SystemExit, match="normalizes its actions differently"):
        main([*args, "--policy", str(tmp_path / "units")])


def test_eval_resume_plays_only_the_next_seeds_and_matches_one_run(tmp_path):
    base = ["eval", "--policy", "pusht-keypoints-mlp", "--n-envs", "2", "--seed", "5"]
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    assert main([*base, "--executors", "open-loop", "--episodes", "4", "--out", str(whole)]) == 0
    assert main([*base, "--executors", "open-loop", "closed-loop", "--episodes", "2",
                 "--out", str(parts)]) == 0
    assert main([*base, "--executors", "open-loop", "--episodes", "4", "--out", str(parts),
                 "--threads", "2", "--resume"]) == 0

    def episodes(folder):
        return json.loads((folder / "open-loop" / "episodes.json").read_text())

    # The deterministic base plays seeds 5..8 alike in one run or in two parts.
    assert [e["seed"] for e in episodes(parts)] == [5, 6, 7, 8]
    assert episodes(parts) == episodes(whole)
    summaries = {s["name"]: s for s in json.loads((parts / "summary.json").read_text())}
    assert summaries["open-loop"]["n_episodes"] == 4 and summaries["open-loop"]["base_seed"] == 5
    assert summaries["closed-loop"]["n_episodes"] == 2    # not re-run, kept
    lines = (parts / "command.txt").read_text().splitlines()
    assert len(lines) == 2 and "--episodes 2" in lines[0] and "--resume" in lines[1]
    # Other settings, fewer episodes than played, or nothing to extend: refused, nothing lost.
    with pytest.raises(SystemExit, match="--n-action-steps 8 -> 4"):
        main([*base, "--episodes", "6", "--n-action-steps", "4", "--out", str(parts),
              "--resume"])
    with pytest.raises(SystemExit, match="already holds 4 episodes"):
        main([*base, "--episodes", "3", "--out", str(parts), "--resume"])
    with pytest.raises(SystemExit, match="nothing to extend"):
        main([*base, "--episodes", "3", "--out", str(tmp_path / "none"), "--resume"])
    assert episodes(parts) == episodes(whole)


def test_eval_bid_uses_the_recorded_weak_checkpoint_and_refuses_the_mlp(tmp_path):
    out = tmp_path / "bid"
    assert main(["eval", "--policy", "pusht-keypoints-cvae", "--executors", "bid-o", "bid-c",
                 "--episodes", "1", "--n-envs", "1", "--bid-samples", "6",
                 "--out", str(out)]) == 0
    assert [r["name"] for r in json.loads((out / "summary.json").read_text())] == \
        ["bid-o", "bid-c"]
    with pytest.raises(SystemExit, match="deterministic"):
        main(["eval", "--policy", "pusht-keypoints-mlp", "--executors", "bid-o",
              "--episodes", "1"])


def test_analyze_writes_the_selection_statistics_of_the_successes(tmp_path, capsys):
    out = tmp_path / "an"
    # Seeds 300004 and 300005 are successes of the shipped selector (deterministic).
    assert main(["analyze", "pusht-keypoints-mlp-tas", "--episodes", "2", "--n-envs", "2",
                 "--seed", "300004", "--out", str(out)]) == 0
    episodes = json.loads((out / "episodes" / "episodes.json").read_text())
    assert all(e["success"] for e in episodes)
    assert len(episodes[0]["trace"]["tas_index"]) == episodes[0]["length"]
    rows = (out / "selection_aligned.csv").read_text().splitlines()
    reference = sorted(e["length"] for e in episodes)[1]         # the median-length episode
    assert len(rows) == 1 + reference
    p = [float(x) for x in rows[1].split(",")[1:9]]
    assert abs(sum(p) - 1.0) < 1e-5
    assert (out / "selection_patterns.png").is_file()
    assert "successful of 2 episodes" in " ".join(capsys.readouterr().out.split())
