"""``tas-sb3 train`` end to end on the toy env: run folder, resume, evaluation, sync episodes."""

import csv
import json
import shutil

import gymnasium as gym
import numpy as np
import pytest
import torch
from rich.console import Console
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv

from tas_sb3 import load_selector
from tas_sb3.cli import main
from tas_sb3.tas.train import (
    PhaseThreads,
    PotentialShaping,
    SyncEpisodePPO,
    TASTrainConfig,
    default_update_threads,
    latest_checkpoint,
    load_base,
    make_train_env,
    open_loop_indices,
    selector_policy_kwargs,
    shared_cores_warning,
    train,
    warm_start,
)

TOY = ["--env", "tas_sb3/ChunkPositionToy-v0", "--obs-type", "none",
       "--base", "tas_sb3.envs.toy:StepStampChunkPolicy", "--k", "6", "--n-envs", "4"]
TINY_PPO = ["--hyperparams", "n_steps:32", "batch_size:64", "n_epochs:2"]


def toy_config(tmp_path, **overrides) -> TASTrainConfig:
    return TASTrainConfig(env="tas_sb3/ChunkPositionToy-v0", obs_type=None,
                          base="tas_sb3.envs.toy:StepStampChunkPolicy", k=6, n_envs=4,
                          log_folder=str(tmp_path), name="run", **overrides)


def read_curve(path):
    with path.open() as f:
        return list(csv.DictReader(f))


def test_train_run_folder_resume_and_evaluation(tmp_path, capsys):
    common = [*TOY, "--log-folder", str(tmp_path), "--name", "toy", "--eval-freq", "256",
              "--eval-episodes", "4", "--final-eval-episodes", "6", "--seed", "3"]
    assert main(["train", *common, "--n-timesteps", "512", *TINY_PPO]) == 0
    run = tmp_path / "toy"
    for name in ("config.json", "command.txt", "learning_curve.csv", "learning_curve.png",
                 "model.zip", "final_eval.json", "tb"):
        assert (run / name).exists(), name
    assert (run / "checkpoints").is_dir() and (run / "eval").is_dir()
    best = json.loads((run / "best_model.json").read_text())
    assert best["env_steps"] in (256, 512) and (run / "best_model.zip").is_file()
    config = json.loads((run / "config.json").read_text())
    assert config["k"] == 6 and config["seed"] == 3 and config["hyperparams"]["n_steps"] == 32
    assert config["sparse_reward"] is True
    curve = read_curve(run / "learning_curve.csv")
    assert [int(r["env_steps"]) for r in curve] == list(range(128, 513, 128))
    assert [r["eval_success"] != "" for r in curve] == [False, True, False, True]

    final = json.loads((run / "final_eval.json").read_text())
    assert final["env_steps"] == 512 and final["n_episodes"] == 6
    assert final["base"]["n_episodes"] == final["tas"]["n_episodes"] == 6
    assert 0.0 <= final["tas"]["success_rate"] <= 1.0
    out = capsys.readouterr().out
    assert "Vanilla-O" in out and "TAS (512 env steps)" in out

    # --resume continues the step count and the learning curve from the run folder's config;
    # of the --hyperparams only the thread count (speed, not recipe) applies.
    assert config["torch_threads"] == 1
    threads = torch.get_num_threads()
    try:
        assert main(["train", "--log-folder", str(tmp_path), "--name", "toy", "--n-timesteps",
                     "768", "--resume", "--hyperparams", "torch_threads:2",
                     "update_threads:1"]) == 0
    finally:
        torch.set_num_threads(threads)  # train() sets the process's thread count
    resumed = json.loads((run / "config.json").read_text())
    assert resumed["torch_threads"] == 2 and resumed["update_threads"] == 1
    assert resumed["hyperparams"] == config["hyperparams"]
    curve = read_curve(run / "learning_curve.csv")
    assert [int(r["env_steps"]) for r in curve] == list(range(128, 769, 128))
    assert [int(r["updates"]) for r in curve] == list(range(1, 7))
    assert json.loads((run / "final_eval.json").read_text())["env_steps"] == 768
    assert PPO.load(run / "model.zip").num_timesteps == 768
    first, resumed_line = (run / "command.txt").read_text().splitlines()
    assert "--env tas_sb3/ChunkPositionToy-v0" in first and "--env" not in resumed_line
    with pytest.raises(SystemExit, match="cannot change k, n_epochs"):
        main(["train", "--log-folder", str(tmp_path), "--name", "toy", "--k", "4", "--resume",
              "--hyperparams", "n_epochs:7", "n_steps:32"])
    with pytest.raises(SystemExit, match="cannot change env"):  # not silently PushT's run
        main(["train", "--log-folder", str(tmp_path), "--name", "toy", "--resume",
              "--env", "tas_sb3/PushT-v0"])
    with pytest.raises(SystemExit, match="cannot change obs_type"):
        main(["train", "--log-folder", str(tmp_path), "--name", "toy", "--resume",
              "--obs-type", "keypoints"])


def test_resume_after_an_interruption_continues_from_the_checkpoint(tmp_path):
    config = toy_config(tmp_path, n_timesteps=512, checkpoint_freq=256, eval_freq=0,
                        final_eval_episodes=0, warm_start_steps=0,
                        hyperparams={"n_steps": 32, "batch_size": 64, "n_epochs": 2})
    train(config, console=Console(quiet=True))
    run = tmp_path / "run"
    # A run stopped after logging 512 steps, its last checkpoint at 256.
    for ckpt in (run / "checkpoints").glob("step_*.zip"):
        if int(ckpt.stem.split("_")[1]) > 256:
            ckpt.unlink()
    assert latest_checkpoint(run) == run / "checkpoints" / "step_256.zip"
    train(TASTrainConfig.load(run), resume=True, console=Console(quiet=True))
    # The rows logged after the checkpoint are replaced, not repeated.
    curve = read_curve(run / "learning_curve.csv")
    assert [int(r["env_steps"]) for r in curve] == list(range(128, 513, 128))
    assert [int(r["updates"]) for r in curve] == list(range(1, 5))
    assert PPO.load(run / "model.zip").num_timesteps == 512


def test_resume_of_a_copied_run_folder_leaves_the_original_untouched(tmp_path):
    common = [*TOY, "--log-folder", str(tmp_path), "--eval-freq", "0",
              "--final-eval-episodes", "0"]
    assert main(["train", *common, "--name", "first", "--n-timesteps", "256", *TINY_PPO]) == 0
    first = tmp_path / "first"
    before = {p.relative_to(first): p.read_bytes() for p in first.rglob("*") if p.is_file()}
    shutil.copytree(first, tmp_path / "longer")
    assert main(["train", *common, "--name", "longer", "--n-timesteps", "512",
                 "--resume"]) == 0
    after = {p.relative_to(first): p.read_bytes() for p in first.rglob("*") if p.is_file()}
    assert after == before
    longer = tmp_path / "longer"
    assert json.loads((longer / "config.json").read_text())["name"] == "longer"
    assert PPO.load(longer / "model.zip").num_timesteps == 512
    commands = (longer / "command.txt").read_text().splitlines()
    assert commands[-2].startswith(f"# cp -r {tmp_path}/first {tmp_path}/longer")
    assert "--name longer --resume" in commands[-1]


def test_new_run_refuses_an_existing_folder(tmp_path):
    args = ["train", *TOY, "--log-folder", str(tmp_path), "--name", "toy", "--n-timesteps", "128",
            "--eval-freq", "0", "--final-eval-episodes", "0", *TINY_PPO]
    main(args)
    with pytest.raises(FileExistsError, match="--resume"):
        main(args)


def test_bad_hyperparameter_names_the_known_ones(tmp_path):
    with pytest.raises(ValueError, match="unknown PPO hyperparameters"):
        toy_config(tmp_path, hyperparams={"n_stepz": 3})


def test_linear_learning_rate_decays_to_zero_over_the_run(tmp_path):
    assert main(["train", *TOY, "--log-folder", str(tmp_path), "--name", "lin",
                 "--n-timesteps", "256", "--eval-freq", "0", "--final-eval-episodes", "0",
                 "--hyperparams", "n_steps:32", "batch_size:64", "n_epochs:1",
                 "learning_rate:lin_0.002"]) == 0
    model = PPO.load(tmp_path / "lin" / "model.zip")
    assert model.lr_schedule(1.0) == pytest.approx(0.002)
    assert model.lr_schedule(0.25) == pytest.approx(0.0005)
    # The last update ran at progress 1 - 256/256: SB3 set the optimizer's rate to 0.
    assert model.policy.optimizer.param_groups[0]["lr"] == pytest.approx(0.0)
    for bad in ("fast", "lin_x", -1.0):
        with pytest.raises(ValueError, match="learning_rate"):
            toy_config(tmp_path, hyperparams={"learning_rate": bad})


def test_selector_activation_is_named_in_the_json_config(tmp_path):
    assert main(["train", *TOY, "--log-folder", str(tmp_path), "--name", "relu",
                 "--n-timesteps", "128", "--eval-freq", "0", "--final-eval-episodes", "0",
                 *TINY_PPO, 'policy_kwargs:{"activation_fn":"ReLU"}']) == 0
    config = json.loads((tmp_path / "relu" / "config.json").read_text())
    assert config["policy_kwargs"] == {"activation_fn": "ReLU"}
    policy = PPO.load(tmp_path / "relu" / "model.zip").policy
    kinds = {type(m) for m in policy.modules()}
    assert torch.nn.ReLU in kinds and torch.nn.Tanh not in kinds
    with pytest.raises(ValueError, match=r"'Relu' is not a torch\.nn module"):
        toy_config(tmp_path, policy_kwargs={"activation_fn": "Relu"})


def test_open_loop_indices_continue_the_chunk_then_replan():
    np.testing.assert_array_equal(open_loop_indices(np.array([-1, 0, 3, 6, 7]), 8),
                                  [0, 1, 4, 7, 0])


def test_warm_start_clones_the_open_loop_choice(tmp_path):
    config = toy_config(tmp_path)
    base = load_base(config.base)
    venv = make_train_env(config, base)
    model = PPO("TASPolicy", venv, policy_kwargs=selector_policy_kwargs(config, base),
                learning_rate=3e-3, seed=0)
    assert warm_start(model, 512, smoothing=0.0, k=config.k) == 512
    obs = venv.reset()
    prev = np.full(4, -1)
    for _ in range(30):
        actions, _ = model.predict(obs, deterministic=True)
        np.testing.assert_array_equal(actions, open_loop_indices(prev, config.k))
        obs, _, dones, infos = venv.step(actions)
        prev = np.where(dones, -1, [info["tas_index"] for info in infos])


def test_sync_episodes_train_on_exactly_one_episode_per_env(tmp_path):
    config = toy_config(tmp_path)
    base = load_base(config.base)
    venv = make_train_env(config, base)
    lengths = []

    class Record(SyncEpisodePPO):
        def train(self):
            lengths.append(self.rollout_buffer.valid.sum(axis=0))
            batches = list(self.rollout_buffer.get(16))
            assert sum(len(b.actions) for b in batches) == self.rollout_buffer.valid.sum()
            super().train()

    model = Record("TASPolicy", venv, n_steps=20, batch_size=16, n_epochs=1, seed=0)
    model.learn(81)  # a rollout is at most 4 × 20 steps: at least two updates
    # ChunkPositionEnv episodes last 10..20 steps: each env contributes one whole episode.
    assert len(lengths) >= 2
    for per_env in lengths:
        assert np.all((per_env >= 10) & (per_env <= 20))
    # The episode statistics (rolling success, ep_rew_mean) are the last rollout's episodes,
    # every env's, not SB3's last 100 to end (with many envs: only the slow failures).
    episodes = [info["l"] for info in model.ep_info_buffer]
    assert sorted(episodes) == sorted(lengths[-1].tolist())
    assert len(model.ep_success_buffer) == venv.num_envs


def test_sync_episodes_need_n_steps_over_the_time_limit(tmp_path):
    config = toy_config(tmp_path)
    venv = make_train_env(config, load_base(config.base))
    model = SyncEpisodePPO("TASPolicy", venv, n_steps=8, batch_size=16, seed=0)
    with pytest.raises(RuntimeError, match="n_steps"):
        model.learn(32)


class CoverageRamp(gym.Env):
    """Coverage rises by 0.1 a step from a start drawn at reset; 5 steps an episode."""

    observation_space = gym.spaces.Box(0, 1, (1,))
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.start = 0, float(self.np_random.uniform(0, 0.5))
        return np.zeros(1, np.float32), {"coverage": self.start}

    def step(self, action):
        self.t += 1
        return (np.zeros(1, np.float32), 0.0, self.t == 5, False,
                {"coverage": self.start + 0.1 * self.t})


def test_potential_shaping_telescopes_to_the_coverage_gained():
    venv = PotentialShaping(DummyVecEnv([CoverageRamp] * 2), coef=2.0, gamma=1.0)
    venv.seed(0)
    venv.reset()
    returns = np.zeros(2)
    for _ in range(10):  # two episodes per env, across the auto-reset
        _, rewards, _, _ = venv.step(np.zeros(2, dtype=np.int64))
        returns += rewards
    np.testing.assert_allclose(returns, 2 * 2.0 * 0.5, rtol=1e-5)


def test_synchronous_ablation_trains_and_evaluates_through_the_same_trainer(tmp_path):
    assert main(["train", *TOY, "--log-folder", str(tmp_path), "--name", "sync",
                 "--n-timesteps", "256", "--eval-freq", "0", "--final-eval-episodes", "4",
                 "--synchronous", *TINY_PPO]) == 0
    config = json.loads((tmp_path / "sync" / "config.json").read_text())
    assert config["synchronous"] is True
    final = json.loads((tmp_path / "sync" / "final_eval.json").read_text())
    assert final["tas"]["n_episodes"] == 4


def test_obs_history_trains_evaluates_and_loads_as_trained(tmp_path):
    assert main(["train", *TOY, "--log-folder", str(tmp_path), "--name", "hist",
                 "--n-timesteps", "256", "--eval-freq", "0", "--final-eval-episodes", "4",
                 "--obs-history", *TINY_PPO]) == 0
    run = tmp_path / "hist"
    assert json.loads((run / "config.json").read_text())["obs_history"] is True
    assert json.loads((run / "final_eval.json").read_text())["tas"]["n_episodes"] == 4
    agent = load_selector(run)
    env = agent.wrap(agent.make_env())
    assert env.observation_space["obs"].shape == (2 * 2,)  # c = 2 toy observations of 2
    assert env.observation_space == agent.model.observation_space


def test_mujoco_presets_pick_the_tasks_base_and_an_end_effector_frame():
    config = TASTrainConfig.for_env("tas_sb3/PegAndCapNoisy-v0", None)
    assert config.base == "peg-and-cap-mlp"
    # Candidates [x, y, z, grip]: offsets from the end effector (obs -7..-5), grip as it is.
    assert config.frame_reference == (17, 18, 19, -1)
    assert config.frame_scale == (0.02, 0.02, 0.02, 1.0) and not config.sparse_reward
    assert TASTrainConfig.for_env("tas_sb3/PegAndCapNoisy-v0", None,
                                  base="mine").base == "mine"


def test_gradient_steps_run_on_update_threads_and_rollouts_on_torch_threads(tmp_path):
    seen: dict[str, set[int]] = {"rollout": set(), "update": set()}

    class Spy(BaseCallback):
        def _on_step(self) -> bool:
            seen["rollout"].add(torch.get_num_threads())
            return True

    config = toy_config(tmp_path, hyperparams={"n_steps": 8, "batch_size": 32, "n_epochs": 1})
    base = load_base(config.base)
    model = PPO("TASPolicy", make_train_env(config, base), n_steps=8, batch_size=32,
                n_epochs=1, policy_kwargs=selector_policy_kwargs(config, base))
    ppo_train = model.train

    def spied_train() -> None:
        seen["update"].add(torch.get_num_threads())
        ppo_train()

    model.train = spied_train
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        model.learn(96, callback=[PhaseThreads(1, 2), Spy()])
        assert seen == {"rollout": {1}, "update": {2}}
        assert torch.get_num_threads() == 1  # and back once training ends
    finally:
        torch.set_num_threads(threads)
    assert 1 <= default_update_threads() <= 4
    # Another job beside two update threads on two cores: a warning that names the fix.
    assert "update_threads:1" in shared_cores_warning(2, load=1.1, cpus=2)
    assert "update_threads:1" in shared_cores_warning(4, load=14.0, cpus=16)
    assert shared_cores_warning(2, load=0.3, cpus=2) is None  # idle
    assert shared_cores_warning(1, load=3.0, cpus=2) is None  # one update thread
    assert shared_cores_warning(4, load=3.0, cpus=16) is None  # cores to spare
    assert TASTrainConfig.for_env().update_threads == 0  # 0: default_update_threads()
    with pytest.raises(ValueError, match="update_threads"):
        toy_config(tmp_path, update_threads=-1)
    with pytest.raises(ValueError, match="torch_threads"):
        toy_config(tmp_path, torch_threads=0)
