"""MuJoCo peg insertion: reset distribution, the success check against exact geometry, the
scripted demonstrator, its failure at a few millimetres of error and under the paper's noise,
and demonstrations the BC trainer reads."""

import json

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env

import tas_sb3  # noqa: F401  (registers the env ids)
from tas_sb3.chunking import load_chunking_policy
from tas_sb3.cli import main
from tas_sb3.envs.insertion import (
    CLEARANCE,
    PEG_HALF,
    PEG_HOME,
    RANDOMIZATION,
    SOCKET_HOME,
    WALL_HEIGHT,
    PegInsertionEnv,
    ScriptedInserter,
    make_noisy_peg_insertion,
)
from tas_sb3.tasks import get_task


def run_demo(env, demo, seed, steps=200):
    obs, _ = env.reset(seed=seed)
    demo.reset(seed)
    for t in range(steps):
        obs, _, terminated, _, info = env.step(demo.act(obs))
        if terminated:
            return info, t + 1
    return info, steps


def test_reset_distribution():
    env = PegInsertionEnv()
    for seed in range(30):
        obs, info = env.reset(seed=seed)
        peg, quat, socket, ee = obs[0:3], obs[3:7], obs[7:10], obs[10:13]
        assert np.all(np.abs(peg[:2] - PEG_HOME) <= RANDOMIZATION + 1e-3)
        assert np.all(np.abs(socket[:2] - SOCKET_HOME) <= RANDOMIZATION) and socket[2] == 0
        assert peg[2] == pytest.approx(PEG_HALF[2], abs=1e-3)
        np.testing.assert_allclose(quat, [1, 0, 0, 0], atol=1e-6)
        assert ee[2] == pytest.approx(0.2, abs=1e-3) and obs[16] == pytest.approx(0.06)
        assert not info["is_success"] and not info["grasped"]
    a, _ = env.reset(seed=4)
    b, _ = env.reset(seed=4)
    np.testing.assert_array_equal(a, b)


def place_peg(env, dx, depth):
    """Put the peg upright with its bottom ``depth`` below the rim, ``dx`` off the centre."""
    q = env.data.qpos
    socket = env.socket_pos
    q[env._peg_qpos:env._peg_qpos + 3] = [socket[0] + dx, socket[1],
                                         WALL_HEIGHT - depth + PEG_HALF[2]]
    import mujoco

    mujoco.mj_forward(env.model, env.data)


def test_success_is_the_inserted_depth_by_geometry():
    env = PegInsertionEnv()
    env.reset(seed=0)
    place_peg(env, 0.0, 0.025)
    assert env.inserted_depth() == pytest.approx(0.025, abs=1e-9)
    assert env._info()["is_success"]
    place_peg(env, 0.0, 0.015)
    assert not env._info()["is_success"]
    # Over the hole only within the clearance: 1 mm in, 1.5 mm out.
    place_peg(env, CLEARANCE * 0.9, 0.025)
    assert env._info()["is_success"]
    place_peg(env, CLEARANCE * 1.5, 0.025)
    assert not env._info()["is_success"] and env._info()["inserted_depth"] == -1.0


def test_scripted_demonstrator_inserts_and_fails_at_3mm():
    env = PegInsertionEnv()
    results = [run_demo(env, ScriptedInserter(), seed) for seed in range(10)]
    assert all(info["is_success"] for info, _ in results)
    lengths = [n for _, n in results]
    assert len(set(lengths)) > 5                  # speed, pauses and paths vary
    for offset in ((0.003, 0.0), (0.0, -0.003)):
        info, _ = run_demo(env, ScriptedInserter(offset), seed=0)
        assert not info["is_success"]


def test_the_papers_noise_hurts_the_scripted_demonstrator():
    env = make_noisy_peg_insertion()
    clean = PegInsertionEnv()
    obs, _ = env.reset(seed=3)
    clean_obs, _ = clean.reset(seed=3)
    np.testing.assert_allclose(env.unwrapped.peg_pos, clean.peg_pos)   # same true state
    assert not np.allclose(obs[:3], clean_obs[:3])                      # what it sees differs
    wins = sum(run_demo(env, ScriptedInserter(), seed)[0]["is_success"] for seed in range(10))
    assert wins <= 5                                # noise-free: 10 of 10 (test above)


def test_envs_pass_sb3_check_env_and_are_registered():
    check_env(PegInsertionEnv())
    for env_id in ("tas_sb3/PegInsertion-v0", "tas_sb3/PegInsertionNoisy-v0"):
        env = gym.make(env_id)
        assert env.spec.max_episode_steps == 200 and env.observation_space.shape == (17,)


def test_collected_demos_train_a_base(tmp_path):
    out = tmp_path / "demos.npz"
    assert main(["collect", "--env", "peg-insertion", "--episodes", "2", "--out",
                 str(out)]) == 0
    with np.load(out) as data:
        assert data["obs"].shape[1] == 17 and data["action"].shape[1] == 4
        assert len(data["episode_ends"]) == 2
    shipped = get_task("peg-insertion").load_demos()
    assert len(shipped.episode_ends) == 50
    assert main(["bc", "--env", "peg-insertion", "--arch", "mlp", "--steps", "20",
                 "--data", str(out), "--out", str(tmp_path / "bc"),
                 "--hyperparams", "horizon:16"]) == 0
    exported = [p for p in (tmp_path / "bc").rglob("config.json")
                if json.loads(p.read_text()).get("arch") == "mlp"]
    policy = load_chunking_policy(exported[0].parent)
    assert policy.config.obs_shape == (17,) and policy.action_dim == 4
