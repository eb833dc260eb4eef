"""The TAS executor equals the training-time wrappers; ``load_selector`` round trip."""

import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnvWrapper

import tas_sb3
from tas_sb3 import TASVecEnvWrapper, TASWrapper
from tas_sb3.envs.toy import ChunkPositionEnv, StepStampChunkPolicy
from tas_sb3.evaluation import evaluate
from tas_sb3.executors import TASExecutor
from tas_sb3.tas.agent import ship_selector
from tas_sb3.tas.train import TASTrainConfig, train

K = 5


class RecordRaw(VecEnvWrapper):
    """Records what the TAS wrapper sends to and gets from the raw envs."""

    def __init__(self, venv):
        super().__init__(venv)
        self.obs, self.starts, self.actions = [], [], []

    def reset(self):
        obs = self.venv.reset()
        self.obs.append(obs)
        self.starts.append(np.ones(self.num_envs, dtype=bool))
        return obs

    def step_async(self, actions):
        self.actions.append(np.array(actions))
        self.venv.step_async(actions)

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        self.obs.append(obs)
        self.starts.append(dones.copy())
        return obs, rewards, dones, infos


def selector(venv, seed=0) -> PPO:
    """An untrained selector: its argmax depends on the obs, candidates and previous index."""
    return PPO("TASPolicy", venv, seed=seed, n_steps=16, batch_size=16)


def test_executor_takes_the_vec_wrappers_actions_across_resets():
    base = StepStampChunkPolicy(horizon=8)
    raw = RecordRaw(DummyVecEnv([ChunkPositionEnv] * 3))
    raw.seed(7)
    venv = TASVecEnvWrapper(raw, base, k=K)
    model = selector(venv)
    obs = venv.reset()
    for _ in range(45):  # episodes last 10..20 steps: every env auto-resets
        actions, _ = model.predict(obs, deterministic=True)
        obs, *_ = venv.step(actions)
    assert sum(s.sum() for s in raw.starts[1:]) >= 3
    assert len({int(a[1]) for step in raw.actions for a in step}) > 2  # index = action[1]

    env = ChunkPositionEnv()
    executor = TASExecutor(model, base, env.observation_space, env.action_space, k=K)
    executor.reset(3)
    for obs, start, expected in zip(raw.obs, raw.starts, raw.actions, strict=False):
        np.testing.assert_array_equal(executor.act(obs, start), expected)


def test_executor_takes_the_single_env_wrappers_actions():
    base = StepStampChunkPolicy(horizon=8)
    tas = TASWrapper(ChunkPositionEnv(), base, k=K)
    model = selector(DummyVecEnv([lambda: TASWrapper(ChunkPositionEnv(), base, k=K)]))
    executor = TASExecutor(model, base, tas.observation_space["obs"], tas.env.action_space, k=K)
    executor.reset(1)
    raw = tas.env
    obs, _ = tas.reset(seed=3)
    raw_obs, start = raw._obs()[None], np.array([True])
    for _ in range(30):
        action, _ = model.predict(obs, deterministic=True)
        executed = executor.act(raw_obs, start)
        obs, _, terminated, truncated, info = tas.step(action)
        assert info["tas_index"] == executor.engine.cache.prev_index[0]
        np.testing.assert_array_equal(executed[0], [raw._t - 1 - info["tas_index"],
                                                    info["tas_index"]])
        if terminated or truncated:
            obs, _ = tas.reset()
        raw_obs, start = raw._obs()[None], np.array([terminated or truncated])


def test_executor_needs_reset_and_a_fresh_start():
    base = StepStampChunkPolicy(horizon=8)
    env = ChunkPositionEnv()
    executor = TASExecutor(None, base, env.observation_space, env.action_space, k=K)
    with pytest.raises(RuntimeError, match="reset"):
        executor.act(np.zeros((1, 2)), [True])
    executor.reset(2)
    with pytest.raises(RuntimeError, match="start every episode"):
        executor.act(np.zeros((2, 2)), [True, False])


def test_load_selector_round_trip(tmp_path):
    config = TASTrainConfig(env="tas_sb3/ChunkPositionToy-v0", obs_type=None,
                            base="tas_sb3.envs.toy:StepStampChunkPolicy", k=K, n_envs=4,
                            n_timesteps=256, eval_freq=0, final_eval_episodes=4,
                            hyperparams={"n_steps": 32, "batch_size": 64, "n_epochs": 2},
                            log_folder=str(tmp_path), name="toy")
    train(config)
    agent = tas_sb3.load_selector(tmp_path / "toy")
    assert agent.k == K and isinstance(agent.base, StepStampChunkPolicy)
    assert agent.model.num_timesteps == 256

    env = agent.wrap(agent.make_env())
    assert isinstance(env, TASWrapper) and env.k == K and env.engine.sparse_reward
    assert env.observation_space == agent.model.observation_space
    obs, _ = env.reset(seed=0)
    trained = PPO.load(tmp_path / "toy" / "model.zip")
    for _ in range(12):
        action, _ = agent.model.predict(obs, deterministic=True)
        assert action == trained.predict(obs, deterministic=True)[0]
        obs, *_ = env.step(action)

    result = evaluate(agent.executor(), agent.make_env, n_episodes=6, n_envs=3, progress=False)
    assert result.n_episodes == 6 and result.name == "tas"

    shipped = ship_selector(tmp_path / "toy", "toy-tas", root=tmp_path / "selectors")
    assert {p.name for p in shipped.iterdir()} == {"model.zip", "config.json",
                                                   "final_eval.json", "README.md"}
    card = (shipped / "README.md").read_text()
    assert 'load_selector("toy-tas")' in card and "Vanilla-O" in card
    assert tas_sb3.load_selector(shipped).model.num_timesteps == 256

    # A VecEnv is wrapped batched, the same way, and training goes on from the loaded model.
    venv = agent.wrap(DummyVecEnv([agent.make_env] * config.n_envs))
    assert isinstance(venv, TASVecEnvWrapper) and venv.engine.sparse_reward
    singles = [agent.wrap(agent.make_env()) for _ in range(config.n_envs)]
    venv.seed(7)
    vec_obs = venv.reset()
    for e, single in enumerate(singles):
        obs, _ = single.reset(seed=7 + e)
        for key, value in obs.items():
            np.testing.assert_array_equal(vec_obs[key][e], value)
    agent.model.set_env(venv)
    agent.model.learn(128, reset_num_timesteps=False)  # one rollout: 4 envs × n_steps 32
    assert agent.model.num_timesteps == 256 + 128
    with pytest.raises(TypeError, match="gymnasium Env or an SB3 VecEnv"):
        agent.wrap("tas_sb3/ChunkPositionToy-v0")


def test_load_selector_names_the_shipped_ones():
    with pytest.raises(FileNotFoundError, match="shipped"):
        tas_sb3.load_selector("no-such-selector")


@pytest.mark.parametrize("name, base, k, horizon", [
    ("pusht-keypoints-vqbet-tas", "pusht-keypoints-vqbet", 6, 8),
    ("pusht-keypoints-cvae-standard-prior-tas", "pusht-keypoints-cvae-standard-prior", 8, 32),
    ("pusht-keypoints-cvae-standard-prior-tas-k16", "pusht-keypoints-cvae-standard-prior", 16, 32),
    ("pusht-keypoints-cvae-tas", "pusht-keypoints-cvae", 8, 32),
    ("pusht-keypoints-diffusion-tas", "pusht-keypoints-diffusion", 8, 32),
    ("pusht-image-diffusion-tas", "pusht-image-diffusion", 8, 32),
    ("pusht-image-diffusion-16k-tas", "pusht-image-diffusion-16k", 8, 32),
    ("pusht-image-vqbet-e2e-tas", "pusht-image-vqbet-e2e", 6, 8),
    ("pusht-image-vqbet-tas", "pusht-image-vqbet", 6, 8),
])
def test_shipped_stochastic_base_selectors_load_and_play(name, base, k, horizon):
    agent = tas_sb3.load_selector(name)
    assert agent.base.metadata["name"] == base and agent.k == k
    assert agent.base.is_stochastic and agent.base.horizon == horizon
    assert agent.config.env == "tas_sb3/PushT-v0"
    env = agent.wrap(agent.make_env())
    obs, _ = env.reset(seed=300000)
    assert obs["candidates"].shape == (k, 2) and obs["mask"].tolist() == [1] + [0] * (k - 1)
    result = evaluate(agent.executor(), agent.make_env, 2, n_envs=2, base_seed=300000,
                      progress=False)
    # The bases sample, so outcomes are not replayed exactly; the episodes run to their end.
    assert all(e.success or e.length == 300 for e in result.episodes)


@pytest.mark.parametrize("name, base", [
    ("pusht-keypoints-mlp-noise-tas", "pusht-keypoints-mlp-noise"),
    ("pusht-image-mlp-tas", "pusht-image-mlp"),
])
def test_shipped_mlp_selectors_replay_their_episodes_exactly(name, base):
    # A deterministic base and argmax selection: the same seeds give the same episodes, step
    # for step. (Across machines float differences may change a few: docs/reproduce.md.)
    agent = tas_sb3.load_selector(name)
    assert agent.base.metadata["name"] == base and agent.k == 8
    assert not agent.base.is_stochastic and agent.base.horizon == 32

    def play():
        return evaluate(agent.executor(), agent.make_env, 2, n_envs=2, base_seed=300000,
                        progress=False).episodes

    first, again = play(), play()
    assert [e.trace for e in first] == [e.trace for e in again]
    assert [(e.success, e.length) for e in first] == [(e.success, e.length) for e in again]
    assert all(e.success or e.length == 300 for e in first)


def _shipped_joint_residual(selector: str):
    """The shipped ``<selector>-residual``: a residual trained jointly from ``selector``."""
    agent = tas_sb3.load_selector(f"{selector}-residual")
    assert agent.config.residual == "joint" and agent.k == 8
    assert agent.config.init_selector == selector
    assert type(agent.model.policy).__name__ == "TASResidualPolicy"
    return agent


def test_shipped_residual_selector_loads_by_name_and_replays_its_episodes():
    # TAS + residual over the noise MLP: deterministic base, argmax selection, the residual's
    # mean; the same seeds replay the same episodes, and it acts through agent.executor().
    agent = _shipped_joint_residual("pusht-keypoints-mlp-noise-tas")

    def play():
        return evaluate(agent.executor(), agent.make_env, 2, n_envs=2, base_seed=300000,
                        progress=False)

    first, again = play(), play()
    assert first.n_episodes == again.n_episodes == 2
    assert [e.trace for e in first.episodes] == [e.trace for e in again.episodes]
    assert all(e.success or e.length == 300 for e in first.episodes)


def test_shipped_diffusion_residual_selector_loads_by_name_and_plays():
    # TAS + residual over the diffusion base: the base samples, so episodes are not replayed
    # exactly; it acts through agent.executor() and its episodes run to their end.
    agent = _shipped_joint_residual("pusht-keypoints-diffusion-tas")
    assert agent.base.metadata["name"] == "pusht-keypoints-diffusion" and agent.base.is_stochastic
    result = evaluate(agent.executor(), agent.make_env, 2, n_envs=2, base_seed=300000,
                      progress=False)
    assert result.n_episodes == 2
    assert all(e.success or e.length == 300 for e in result.episodes)
