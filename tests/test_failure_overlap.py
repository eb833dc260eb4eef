"""``benchmarks/failure_overlap.py`` counts shared failures of evaluations on the same seeds."""

import json
from pathlib import Path

import pytest
from conftest import load_benchmark


def _script():
    return load_benchmark("failure_overlap")


def _write(folder: Path, successes: list[bool]) -> Path:
    folder.mkdir(parents=True)
    episodes = [{"seed": 100 + i, "success": ok, "length": 10 if ok else 300,
                 "max_coverage": 1.0 if ok else 0.5} for i, ok in enumerate(successes)]
    (folder / "episodes.json").write_text(json.dumps(episodes))
    return folder


def test_counts_shared_failures_and_the_independent_expectation(tmp_path, capsys):
    a = _write(tmp_path / "a", [False, False, True, True])   # fails seeds 100, 101
    b = _write(tmp_path / "b", [False, True, False, True])   # fails seeds 100, 102
    _script().main([str(a), str(b)])
    out = capsys.readouterr().out
    assert ("2 of 4 failed (mean length 300, mean max coverage 0.500; stalled 0, partial 2, "
            "near miss 0)") in out
    assert "1 failures in common (1.0 expected if independent)" in out
    # a solves 102 where b fails, b solves 101 where a fails: one coin each way, p = 1.
    assert f"solved by {a} only: 1, by {b} only: 1 (exact McNemar p = 1)" in out


def test_mcnemar_p_is_the_two_sided_binomial_tail():
    mcnemar_p = _script().mcnemar_p
    # 9 of 10 discordant episodes one way: 2 * P(X <= 1), X ~ Bin(10, 1/2) = 2 * 11 / 1024.
    assert mcnemar_p(9, 1) == pytest.approx(22 / 1024)
    assert mcnemar_p(1, 9) == mcnemar_p(9, 1)
    assert mcnemar_p(5, 5) == 1.0 and mcnemar_p(0, 0) == 1.0
    assert mcnemar_p(20, 0) == pytest.approx(2 / 2**20)


def test_refuses_evaluations_of_different_seeds(tmp_path):
    a = _write(tmp_path / "a", [False, True])
    b = _write(tmp_path / "b", [False, True, True])
    with pytest.raises(SystemExit, match="different seeds"):
        _script().main([str(a), str(b)])


def test_common_seeds_compares_on_the_seeds_both_ran(tmp_path, capsys):
    a = _write(tmp_path / "a", [False, True])                 # seeds 100, 101
    b = _write(tmp_path / "b", [True, False, False, False])   # seeds 100..103
    _script().main([str(a), str(b), "--common-seeds"])
    out = capsys.readouterr().out
    assert "on the 2 seeds they all ran (100..101)" in out
    assert f"{b}: 1 of 2 failed" in out                      # 102 and 103 left out
    assert f"solved by {a} only: 1, by {b} only: 1" in out


def test_failures_are_classed_by_how_far_they_got():
    script = _script()
    coverage = {1: 0.0, 2: 0.099, 3: 0.1, 4: 0.79, 5: 0.8, 6: 0.96}
    episodes = {s: {"max_coverage": c} for s, c in coverage.items()}
    assert script.failure_classes(episodes, {1, 2, 3, 4, 5}) == {
        "stalled": 2, "partial": 2, "near miss": 1}


def test_pusht_start_angles_follow_the_first_state():
    # Seed 300000's first state, from the env itself: its angle against the goal's (pi / 4).
    import gymnasium as gym
    import numpy as np

    import tas_sb3  # noqa: F401

    angle = gym.make("tas_sb3/PushT-v0", obs_type="state").reset(seed=300000)[0][4]
    want = np.degrees(abs((angle - np.pi / 4 + np.pi) % (2 * np.pi) - np.pi))
    got = _script().start_angle_errors([300000])[300000]
    assert got == pytest.approx(want) and 0 <= got <= 180
