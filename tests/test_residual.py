"""Residual RL: the executed action, zero-residual equivalence with the base, the joint
TAS + residual distribution, and the two-stage schedule."""

import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.vec_env import DummyVecEnv
from torch.distributions import Categorical, Normal

import tas_sb3  # also registers the policy names
from tas_sb3.chunking import MinMaxNormalizer, load_chunking_policy
from tas_sb3.envs.toy import ChunkPositionEnv, StepStampChunkPolicy
from tas_sb3.executors import OpenLoopExecutor
from tas_sb3.tas.residual import (
    STAGE_FROZEN,
    STAGE_JOINT,
    STAGE_TAS,
    ResidualAction,
    ResidualSchedule,
    ResidualVecEnvWrapper,
    ResidualWrapper,
    TASResidualVecEnvWrapper,
)
from tas_sb3.tasks import get_task

TINY = {"n_steps": 32, "batch_size": 64, "n_epochs": 2, "seed": 0, "device": "cpu"}


def toy_base():
    return StepStampChunkPolicy(horizon=10, action_normalizer=MinMaxNormalizer(
        np.array([0.0, 0.0]), np.array([20.0, 9.0])))


def test_executed_action_is_base_plus_scaled_residual_in_normalized_units():
    base = StepStampChunkPolicy(action_normalizer=MinMaxNormalizer(np.array([0.0, 0.0]),
                                                                   np.array([10.0, 20.0])))
    space = spaces.Box(np.float32([0, 0]), np.float32([5.2, 100]), dtype=np.float32)
    act = ResidualAction(base, space, scale=0.1)
    # Half-spans 5 and 10: +0.1 normalized is +0.5 in x, the clipped -1 is -1.0 in y; then x is
    # clipped to the env's 5.2.
    np.testing.assert_allclose(act(np.array([[5.0, 5.0]]), np.array([[1.0, -2.0]])),
                               [[5.2, 4.0]], rtol=1e-6)
    np.testing.assert_allclose(act(np.array([[1.0, 5.0]]), np.array([[0.5, 0.25]])),
                               [[1.25, 5.25]], rtol=1e-6)
    # Without normalization statistics the residual is in env units.
    raw = ResidualAction(StepStampChunkPolicy(), space, scale=0.5)
    np.testing.assert_allclose(raw(np.array([[1.0, 1.0]]), np.array([[1.0, -1.0]])),
                               [[1.5, 0.5]])
    with pytest.raises(ValueError, match="residual_scale"):
        ResidualAction(base, space, scale=0.0)
    with pytest.raises(TypeError, match="Box"):
        ResidualAction(base, spaces.Discrete(3))


def test_zero_residual_reproduces_the_base_run_open_loop_exactly():
    task = get_task("pusht-keypoints")
    base = load_chunking_policy("pusht-keypoints-mlp")
    n, seeds = 3, [11, 12, 13]
    venv = DummyVecEnv([task.make_env] * n)
    venv.seed(seeds[0])                       # the next reset seeds env e with seeds[0] + e
    residual = ResidualVecEnvWrapper(venv, base, n_action_steps=8)
    ref_envs = [task.make_env() for _ in range(n)]
    ref_obs = np.stack([env.reset(seed=s)[0] for env, s in zip(ref_envs, seeds, strict=True)])
    obs = residual.reset()
    np.testing.assert_array_equal(obs["obs"], base.obs_normalizer.normalize(ref_obs))
    executor = OpenLoopExecutor(base, 8)
    executor.reset(n)
    start = np.ones(n, dtype=bool)
    low, high = ref_envs[0].action_space.low, ref_envs[0].action_space.high
    for _ in range(40):
        ref_actions = np.clip(executor.act(ref_obs, start), low, high)
        start[:] = False
        obs, _, dones, infos = residual.step(np.zeros((n, 2), dtype=np.float32))
        np.testing.assert_array_equal([i["executed_action"] for i in infos], ref_actions)
        ref_obs = np.stack([env.step(a)[0] for env, a in zip(ref_envs, ref_actions,
                                                            strict=True)])
        np.testing.assert_array_equal(obs["obs"], base.obs_normalizer.normalize(ref_obs))
        assert not dones.any()


def test_residual_wrapper_passes_check_env_and_reports_its_actions():
    env = ResidualWrapper(ChunkPositionEnv(), toy_base(), n_action_steps=4)
    check_env(env)
    obs, _ = env.reset(seed=0)
    assert obs["base_action"].shape == (2,)
    _, _, _, _, info = env.step(np.array([0.5, 0.0], dtype=np.float32))
    np.testing.assert_allclose(info["executed_action"], info["base_action"] + [0.5, 0.0],
                               rtol=1e-6)   # 0.1 * 0.5 * half-span 10


def joint_model(n_envs=4):
    base = toy_base()
    venv = TASResidualVecEnvWrapper(DummyVecEnv([ChunkPositionEnv] * n_envs), base, k=6,
                                    sparse_reward=True)
    return PPO("TASResidualPolicy", venv, **TINY), venv


def test_joint_log_prob_is_the_sum_of_a_categorical_and_a_gaussian():
    model, venv = joint_model()
    policy = model.policy
    obs_t = policy.obs_to_tensor(venv.reset())[0]
    for _ in range(3):
        obs_t = policy.obs_to_tensor(venv.step(np.zeros((4, 3), dtype=np.float32))[0])[0]
    policy.set_stage(STAGE_JOINT)
    with torch.no_grad():
        # Make the residual head non-trivial so that its mean depends on the input.
        for p in policy.residual_net.parameters():
            p.add_(0.1 * torch.randn_like(p))
        actions = torch.tensor([[0.0, 0.3, -0.2], [2.0, -1.0, 0.5], [1.0, 0.0, 0.0],
                                [3.0, 0.9, 0.9]])
        _, log_prob, _ = policy.evaluate_actions(obs_t, actions)
        batch = policy.pi_features_extractor.inputs(obs_t)
        features, candidates = batch.features, batch.candidates
        torch.testing.assert_close(features, policy.extract_features(obs_t))
        logits = policy.selector_logits(obs_t)
        index = actions[:, 0].long()
        mean = policy.residual_net(torch.cat([features, candidates[torch.arange(4), index]], -1))
        std = torch.full_like(mean, np.exp(-1.0))
        cat_part = Categorical(logits=logits).log_prob(index)
        gauss_part = Normal(mean, std).log_prob(actions[:, 1:]).sum(-1)
        torch.testing.assert_close(log_prob, cat_part + gauss_part)
        policy.set_stage(STAGE_TAS)
        torch.testing.assert_close(policy.evaluate_actions(obs_t, actions)[1], cat_part)
        sampled, _, _ = policy(obs_t)
        assert torch.all(sampled[:, 1:] == 0)          # no residual before the switch
        policy.set_stage(STAGE_FROZEN)
        torch.testing.assert_close(policy.evaluate_actions(obs_t, actions)[1], gauss_part)
        sampled, _, _ = policy(obs_t)
        torch.testing.assert_close(sampled[:, 0], logits.argmax(-1).float())


def test_frozen_stage_trains_the_residual_and_leaves_the_selector_unchanged():
    model, _ = joint_model()
    model.policy.set_stage(STAGE_FROZEN)
    selector = {k: v.clone() for k, v in model.policy.selector.state_dict().items()}
    residual = {k: v.clone() for k, v in model.policy.residual_net.state_dict().items()}
    model.learn(256)
    for k, v in model.policy.selector.state_dict().items():
        torch.testing.assert_close(v, selector[k], rtol=0, atol=0)
    assert any(not torch.equal(v, residual[k])
               for k, v in model.policy.residual_net.state_dict().items())


def test_the_schedule_switches_at_the_threshold_and_the_stage_survives_save_load(tmp_path):
    model, _ = joint_model()
    never = ResidualSchedule(STAGE_JOINT, threshold=1.01, min_episodes=5)
    model.learn(256, callback=never)
    assert never.switched_at is None and int(model.policy.stage) == STAGE_TAS
    now = ResidualSchedule(STAGE_FROZEN, threshold=0.0, min_episodes=5)
    model.learn(256, callback=now, reset_num_timesteps=False)
    # Decided at a rollout start: the first one after >= 5 episodes had ended.
    assert now.switched_at is not None and now.switched_at % 128 == 0
    assert int(model.policy.stage) == STAGE_FROZEN
    model.save(tmp_path / "joint.zip")
    loaded = PPO.load(tmp_path / "joint.zip", device="cpu")
    assert int(loaded.policy.stage) == STAGE_FROZEN
    assert not any(p.requires_grad for p in loaded.policy.selector.parameters())


def test_residual_policy_starts_at_the_base_with_a_fixed_log_std():
    venv = ResidualVecEnvWrapper(DummyVecEnv([ChunkPositionEnv] * 4), toy_base(),
                                 n_action_steps=4)
    model = PPO("ResidualPolicy", venv, **TINY)
    obs = venv.reset()
    action, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(action, np.zeros((4, 2)))
    log_std = model.policy.log_std.detach().clone()
    torch.testing.assert_close(log_std, torch.full((2,), -1.0))
    model.learn(256)
    torch.testing.assert_close(model.policy.log_std.detach(), log_std)
    arch = model.policy.net_arch
    assert arch == {"pi": [256, 256], "vf": [256, 256]}


@pytest.mark.parametrize("mode", ["base", "joint"])
def test_train_runs_each_residual_mode_end_to_end(tmp_path, mode):
    from tas_sb3.cli import main

    args = ["train", "--env", "tas_sb3/ChunkPositionToy-v0", "--obs-type", "none",
            "--base", "tas_sb3.envs.toy:StepStampChunkPolicy", "--k", "6", "--n-envs", "4",
            "--log-folder", str(tmp_path), "--name", mode, "--n-timesteps", "1536",
            "--eval-freq", "256", "--eval-episodes", "4", "--final-eval-episodes", "4",
            "--residual", mode, "--residual-threshold", "0.0",
            "--hyperparams", "n_steps:32", "batch_size:64", "n_epochs:2", "warm_start_steps:64"]
    assert main(args) == 0
    import json

    final = json.loads((tmp_path / mode / "final_eval.json").read_text())
    method = {"base": "residual", "joint": "tas+residual"}[mode]
    assert final["method"] == method and final[method]["n_episodes"] == 4
    model = PPO.load(tmp_path / mode / "model.zip", device="cpu")
    if mode == "joint":
        switch = json.loads((tmp_path / mode / "residual_switch.json").read_text())
        assert 0 < switch["env_steps"] <= 1536 and int(model.policy.stage) == STAGE_JOINT
        # Loaded by path, it runs through the evaluation runner (not through a TAS wrapper),
        # and its model card says what it is and how to run it.
        from tas_sb3.evaluation import evaluate
        from tas_sb3.tas.agent import ship_selector

        agent = tas_sb3.load_selector(tmp_path / mode)
        result = evaluate(agent.executor(), agent.make_env, 4, n_envs=2, progress=False)
        assert result.n_episodes == 4
        with pytest.raises(ValueError, match=r"agent\.executor\(\)"):
            agent.wrap(agent.make_env())
        card = (ship_selector(tmp_path / mode, "toy-joint", root=tmp_path / "shipped")
                / "README.md").read_text()
        assert "| TAS + residual |" in card and "with a residual (scale 0.1; TAS + residual)" \
            in card and "agent.executor()" in card and "agent.wrap" not in card
    else:
        assert type(model.policy).__name__ == "ResidualPolicy"


def test_tas_frozen_starts_from_a_trained_selector_and_continues_its_step_count(tmp_path):
    import json

    from tas_sb3.cli import main

    toy = ["--env", "tas_sb3/ChunkPositionToy-v0", "--obs-type", "none",
           "--base", "tas_sb3.envs.toy:StepStampChunkPolicy", "--k", "6", "--n-envs", "4",
           "--log-folder", str(tmp_path), "--eval-freq", "0", "--final-eval-episodes", "0"]
    ppo = ["--hyperparams", "n_steps:32", "batch_size:64", "n_epochs:2"]
    assert main(["train", *toy, "--name", "tas", "--n-timesteps", "256", *ppo]) == 0
    tas = PPO.load(tmp_path / "tas" / "model.zip", device="cpu")
    assert main(["train", *toy, "--name", "frozen", "--n-timesteps", "512", "--residual",
                 "tas-frozen", "--residual-threshold", "0.0", "--init-selector",
                 str(tmp_path / "tas"), *ppo]) == 0
    model = PPO.load(tmp_path / "frozen" / "model.zip", device="cpu")
    assert model.num_timesteps == 512
    curve = (tmp_path / "frozen" / "learning_curve.csv").read_text().splitlines()
    assert int(curve[1].split(",")[0]) == tas.num_timesteps + 128
    # The selector was frozen after the switch: still the TAS run's weights.
    switch = json.loads((tmp_path / "frozen" / "residual_switch.json").read_text())
    assert switch["stage"] == "tas-frozen" and int(model.policy.stage) == STAGE_FROZEN
    trained = tas.policy.selector.state_dict()
    for name, value in model.policy.selector.state_dict().items():
        torch.testing.assert_close(value, trained[name], rtol=0, atol=0)
