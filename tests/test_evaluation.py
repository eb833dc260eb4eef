"""Executors and the evaluation runner, on scripted policies and envs whose outcome is known."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from tas_sb3.evaluation import evaluate, wilson_interval
from tas_sb3.executors import ClosedLoopExecutor, Executor, ObsHistory, OpenLoopExecutor


class StampPolicy:
    """Chunk position ``p`` predicted from newest observation ``[t]`` is ``[t, p]``."""

    obs_horizon, horizon, action_dim, is_stochastic = 2, 6, 2, False

    def __init__(self):
        self.calls: list[int] = []

    def predict_chunk(self, obs_history):
        obs_history = np.asarray(obs_history)
        self.calls.append(len(obs_history))
        t = obs_history[:, -1, 0]
        p = np.arange(self.horizon)
        return np.stack(np.broadcast_arrays(t[:, None], p[None]), axis=-1).astype(np.float32)


def test_open_loop_executes_n_actions_per_chunk_and_replans_at_episode_start():
    policy = StampPolicy()
    executor = OpenLoopExecutor(policy, n_action_steps=3)
    executor.reset(2)
    positions, stamps = [], []
    for t in range(7):
        start = np.array([t == 0, t in (0, 4)])          # env 1 starts a new episode at t = 4
        actions = executor.act(np.array([[t], [t]], dtype=np.float32), start)
        stamps.append(actions[:, 0].tolist())
        positions.append(actions[:, 1].tolist())
    assert [p[0] for p in positions] == [0, 1, 2, 0, 1, 2, 0]
    assert [p[1] for p in positions] == [0, 1, 2, 0, 0, 1, 2]
    assert [s[1] for s in stamps] == [0, 0, 0, 3, 4, 4, 4]
    assert policy.calls == [2, 2, 1, 1]                   # batched over the envs that replan


def test_closed_loop_replans_every_step():
    policy = StampPolicy()
    executor = ClosedLoopExecutor(policy)
    executor.reset(3)
    for t in range(4):
        actions = executor.act(np.full((3, 1), t, dtype=np.float32), np.full(3, t == 0))
        np.testing.assert_array_equal(actions, [[t, 0]] * 3)
    assert policy.calls == [3, 3, 3, 3]


def test_obs_history_pads_episode_starts_by_repetition():
    history = ObsHistory(3)
    h = history.push(np.array([[1.0], [5.0]]), np.array([True, True]))
    np.testing.assert_array_equal(h[:, :, 0], [[1, 1, 1], [5, 5, 5]])
    h = history.push(np.array([[2.0], [6.0]]), np.array([False, True]))
    np.testing.assert_array_equal(h[:, :, 0], [[1, 1, 2], [6, 6, 6]])


def test_executor_checks_its_batch():
    executor = OpenLoopExecutor(StampPolicy(), n_action_steps=2)
    with pytest.raises(RuntimeError, match="reset"):
        executor.act(np.zeros((1, 1)), [True])
    executor.reset(2)
    with pytest.raises(ValueError, match="n_envs=2"):
        executor.act(np.zeros((3, 1)), [True] * 3)
    with pytest.raises(ValueError, match="n_action_steps"):
        OpenLoopExecutor(StampPolicy(), n_action_steps=7)


class ScriptedEnv(gym.Env):
    """Episode with seed ``s`` lasts ``3 + s % 5`` steps and succeeds iff ``s % 4 == 0``.

    The agent sits where the action says; coverage at step ``t`` of ``L`` is ``t / L`` for a
    success and half that otherwise (max 1.0 or 0.5).
    """

    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,))
    action_space = gym.spaces.Box(-np.inf, np.inf, (2,))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.length, self.succeeds, self.t = 3 + seed % 5, seed % 4 == 0, 0
        return np.array([0.0], np.float32), {"agent_pos": np.zeros(2), "coverage": 0.0}

    def step(self, action):
        self.t += 1
        done = self.t == self.length
        coverage = self.t / self.length * (1.0 if self.succeeds else 0.5)
        info = {"agent_pos": np.asarray(action, float), "coverage": coverage,
                "is_success": done and self.succeeds}
        return np.array([self.t], np.float32), 1.0, done and self.succeeds, done, info


class SquareExecutor(Executor):
    """Moves the agent to ``[t², 0]`` at step ``t``: speeds 1, 3, 5, ... (mean L), accel 2."""

    name = "square"

    def reset(self, n_envs):
        super().reset(n_envs)
        self.t = np.zeros(n_envs)

    def act(self, obs, episode_start):
        obs, start = self._check_batch(obs, episode_start)
        self.t[start] = 0
        self.t += 1
        return np.stack([self.t ** 2, np.zeros(self.n_envs)], axis=1)


def test_wilson_interval_matches_hand_computation():
    # 5 of 20: p = 0.25, centre (p + z²/2n) / (1 + z²/n) = 0.2903, half-width 0.1784.
    low, high = wilson_interval(5, 20)
    assert low == pytest.approx(0.1119, abs=1e-4) and high == pytest.approx(0.4687, abs=1e-4)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == pytest.approx(1.0)


@pytest.mark.parametrize("n_envs", [1, 6])
def test_runner_metrics_on_a_known_outcome(n_envs, tmp_path):
    executor = SquareExecutor(StampPolicy())
    result = evaluate(executor, ScriptedEnv, 20, n_envs=n_envs, base_seed=0, progress=False)
    s = result.summary()
    assert [e.episode for e in result.episodes] == list(range(20))
    assert [e.seed for e in result.episodes] == list(range(20))
    assert s["n_episodes"] == 20 and s["n_successes"] == 5
    assert s["success_ci_low"] == pytest.approx(0.1119, abs=1e-4)
    assert s["mean_length"] == 5.0                        # lengths 3..7, each four times
    assert s["mean_max_coverage"] == pytest.approx(0.25 * 1.0 + 0.75 * 0.5)
    assert s["mean_speed"] == pytest.approx(5.0)          # mean of 1, 3, ..., 2L-1 is L
    assert s["mean_acceleration"] == pytest.approx(2.0)
    result.save(tmp_path)
    log = json.loads((tmp_path / "episodes.json").read_text())
    assert log[4] == {"episode": 4, "seed": 4, "success": True, "max_coverage": 1.0,
                      "length": 7, "total_reward": 7.0, "mean_speed": 7.0,
                      "mean_acceleration": 2.0}
    assert (tmp_path / "episodes.csv").read_text().startswith("episode,seed,success")
    # Where it ran goes with the numbers: a re-run elsewhere can differ in a few episodes.
    env = json.loads((tmp_path / "summary.json").read_text())["environment"]
    assert env["torch"] == torch.__version__ and env["numpy"] == np.__version__
    assert env["torch_threads"] == torch.get_num_threads() and env["cpu"]


class TwoStageByOdds(gym.Env):
    """Two subtasks: episode ``seed`` completes ``seed % 3`` of them (0, 1 or 2) in 3 steps."""

    observation_space = gym.spaces.Box(-1, 1, (1,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.goal, self.t = seed % 3, 0
        return np.zeros(1, np.float32), {"subtasks_done": 0, "n_subtasks": 2}

    def step(self, action):
        self.t += 1
        done = min(self.t, self.goal)
        return (np.zeros(1, np.float32), 0.0, self.t == 3, False,
                {"subtasks_done": done, "n_subtasks": 2, "is_success": done == 2})


def test_runner_reports_subtask_success_rates_with_intervals():
    result = evaluate(ClosedLoopExecutor(StampPolicy()), TwoStageByOdds, 9, n_envs=4,
                      base_seed=0, progress=False)
    s = result.summary()
    # Seeds 0..8 complete 0,1,2,0,1,2,0,1,2 subtasks: SR1 = 6/9, SR2 = 3/9 = success.
    assert s["sr1"] == pytest.approx(6 / 9) and s["sr2"] == pytest.approx(3 / 9)
    assert s["success_rate"] == s["sr2"]
    assert (s["sr1_ci_low"], s["sr1_ci_high"]) == pytest.approx(wilson_interval(6, 9))
    assert [e.subtasks_done for e in result.episodes] == [0, 1, 2] * 3
    assert "sr1" not in evaluate(ClosedLoopExecutor(StampPolicy()), lambda: gym.make(
        "tas_sb3/ChunkPositionToy-v0"), 2, progress=False).summary()
