"""``benchmarks/failure_overlap.py`` counts shared failures of evaluations on the same seeds."""

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "failure_overlap.py"


def _script():
    spec = importlib.util.spec_from_file_location("failure_overlap", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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
    assert "2 of 4 failed (mean length 300, mean max coverage 0.500)" in out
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
