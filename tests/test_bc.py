"""The behaviour-cloning trainer: windows, run folder, resume, and the ``tas-sb3 bc`` command."""

import json
import shutil

import numpy as np
import pytest
import torch

from tas_sb3.chunking import MinMaxNormalizer, MLPConfig, MLPPolicy, load_chunking_policy
from tas_sb3.chunking.bc import BCConfig, BCWindows, split_episodes, train_bc
from tas_sb3.cli import main


def test_windows_pad_by_repetition_within_episodes():
    obs = np.arange(7, dtype=np.float32)[:, None]          # two episodes: 0..3 and 4..6
    actions = 10 + np.arange(7, dtype=np.float32)[:, None]
    windows = BCWindows(obs, actions, np.array([4, 7]), obs_horizon=2, horizon=3)
    assert len(windows) == 7
    o, a = windows.get(torch.arange(7))
    np.testing.assert_array_equal(o[:, :, 0].numpy(),
                                  [[0, 0], [0, 1], [1, 2], [2, 3], [4, 4], [4, 5], [5, 6]])
    np.testing.assert_array_equal(a[:, :, 0].numpy() - 10,
                                  [[0, 1, 2], [1, 2, 3], [2, 3, 3], [3, 3, 3],
                                   [4, 5, 6], [5, 6, 6], [6, 6, 6]])


def test_pad_after_caps_the_repeated_actions():
    obs = np.arange(10, dtype=np.float32)[:, None]
    windows = BCWindows(obs, obs, np.array([10]), obs_horizon=1, horizon=4, pad_after=1)
    _, a = windows.get(torch.arange(len(windows)))
    assert len(windows) == 8                              # t = 8 would repeat 9 twice
    np.testing.assert_array_equal(a[-1, :, 0].numpy(), [7, 8, 9, 9])


def test_split_is_by_episode_and_seeded():
    train, val = split_episodes(206, 0.05, seed=0)
    assert len(val) == 10 and len(train) == 196 and not set(train) & set(val)
    np.testing.assert_array_equal(val, split_episodes(206, 0.05, seed=0)[1])


def _toy_run(tmp_path, steps: int, resume: bool = False) -> MLPPolicy:
    """40 BC steps on three random episodes, with dropout and noise, so RNG state matters."""
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(60, 4)).astype(np.float32)
    actions = obs[:, :2] * 3
    config = MLPConfig(obs_shape=(4,), horizon=4, hidden_dims=(32,), dropout=0.1)
    torch.manual_seed(0)
    policy = MLPPolicy(config, MinMaxNormalizer.fit(obs), MinMaxNormalizer.fit(actions))
    cfg = BCConfig(steps=steps, batch_size=16, warmup_steps=5, eval_every=10,
                   checkpoint_every=20, early_step=10, obs_noise=0.01, val_fraction=0.25)
    return train_bc(policy, obs, actions, np.array([20, 40, 60]), cfg, tmp_path, resume=resume)


def test_run_folder_and_resume_match_an_uninterrupted_run(tmp_path):
    _toy_run(tmp_path / "full", 40)
    for name in ("policy", "early", "last", "best_val", "checkpoints/step_20",
                 "checkpoints/step_40"):
        assert (tmp_path / "full" / name / "model.safetensors").is_file(), name
    assert load_chunking_policy(tmp_path / "full/early").metadata["step"] == 10
    assert load_chunking_policy(tmp_path / "full/policy").metadata["step"] == 40
    run = json.loads((tmp_path / "full/run.json").read_text())
    assert run["bc_config"]["steps"] == 40 and len(run["val_episodes"]) == 1
    assert load_chunking_policy(tmp_path / "full/policy").metadata["val_episodes"] \
        == run["val_episodes"]

    # A run killed after step 30: its last resumable checkpoint is step 20.
    shutil.copytree(tmp_path / "full", tmp_path / "resumed")
    shutil.rmtree(tmp_path / "resumed/checkpoints/step_40")
    _toy_run(tmp_path / "resumed", 40, resume=True)
    full = load_chunking_policy(tmp_path / "full/last").state_dict()
    resumed = load_chunking_policy(tmp_path / "resumed/last").state_dict()
    for key, value in full.items():
        torch.testing.assert_close(resumed[key], value, rtol=0, atol=0)
    steps = [json.loads(line)["step"] for line in (tmp_path / "resumed/log.jsonl").open()]
    assert steps == [10, 20, 30, 40]


def test_bc_command_trains_pusht_keypoints(tmp_path):
    out = tmp_path / "run"
    rc = main(["bc", "--env", "pusht-keypoints", "--arch", "mlp", "--steps", "30", "--out",
               str(out), "--hyperparams", "hidden_dims:[64]", "eval_every:30",
               "early_step:10", "batch_size:64"])
    assert rc == 0
    policy = load_chunking_policy(out / "policy")
    assert policy.metadata["task"] == "pusht-keypoints"
    assert policy.config.obs_shape == (20,) and policy.horizon == 32
    assert policy.predict_chunk(np.full((2, 2, 20), 200.0)).shape == (2, 32, 2)


def test_init_from_starts_at_a_checkpoint_and_refuses_another_network(tmp_path):
    start = _toy_run(tmp_path / "start", 40)
    rng = np.random.default_rng(1)
    obs = 5 + 2 * rng.normal(size=(60, 4)).astype(np.float32)   # other data, other bounds
    actions = obs[:, :2] * 3
    config = MLPConfig(obs_shape=(4,), horizon=4, hidden_dims=(32,), dropout=0.1)
    fresh = MLPPolicy(config, MinMaxNormalizer.fit(obs), MinMaxNormalizer.fit(actions))
    # A learning rate too small to move the weights: the run exports its starting point.
    cfg = BCConfig(steps=1, batch_size=16, lr=1e-12, warmup_steps=0, eval_every=1,
                   checkpoint_every=1, early_step=1, val_fraction=0.0,
                   init_from=str(tmp_path / "start/policy"))
    out = train_bc(fresh, obs, actions, np.array([30, 60]), cfg, tmp_path / "cont")
    np.testing.assert_array_equal(out.obs_normalizer.low, start.obs_normalizer.low)
    np.testing.assert_array_equal(out.action_normalizer.high, start.action_normalizer.high)
    history = rng.normal(size=(3, 2, 4)).astype(np.float32)
    np.testing.assert_allclose(out.predict_chunk(history), start.predict_chunk(history),
                               rtol=0, atol=1e-5)

    wider = MLPPolicy(MLPConfig(obs_shape=(4,), horizon=4, hidden_dims=(64,)),
                      MinMaxNormalizer.fit(obs), MinMaxNormalizer.fit(actions))
    with pytest.raises(ValueError, match="different network"):
        train_bc(wider, obs, actions, np.array([30, 60]), cfg, tmp_path / "wider")
    other_obs = MLPPolicy(MLPConfig(obs_shape=(5,), horizon=4, hidden_dims=(32,)),
                          MinMaxNormalizer.fit(np.ones((2, 5))), MinMaxNormalizer.fit(actions))
    with pytest.raises(ValueError, match="obs_shape"):
        train_bc(other_obs, np.ones((60, 5), np.float32), actions, np.array([30, 60]), cfg,
                 tmp_path / "other")
