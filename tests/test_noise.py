"""The paper's noise model: per-episode bias and per-step noise, with the right statistics;
quaternion noise is a rotation of the given angle."""

import gymnasium as gym
import numpy as np
import pytest

from tas_sb3.envs.noise import PAPER_NOISE, NoiseGroup, ObservationNoise, perturb_quaternion


class Still(gym.Env):
    """A constant observation: position (0, 0, 0), identity quaternion, a velocity of 0."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (8,), np.float64)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)
    OBS = np.array([0, 0, 0, 1, 0, 0, 0, 0], dtype=np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.OBS.copy(), {}

    def step(self, action):
        return self.OBS.copy(), 0.0, False, False, {}


def noisy() -> ObservationNoise:
    pos_bias, pos_obs = PAPER_NOISE["part_position"]
    rot_bias, rot_obs = PAPER_NOISE["part_rotation"]
    return ObservationNoise(Still(), {
        "pos": NoiseGroup(range(3), pos_bias, pos_obs),
        "rot": NoiseGroup(range(3, 7), rot_bias, rot_obs, kind="quaternion"),
        "vel": NoiseGroup([7], 0.0, PAPER_NOISE["ee_linear_velocity"][1])})


def test_bias_is_fixed_per_episode_and_noise_fresh_per_step():
    env = noisy()
    biases, steps = [], []
    for episode in range(400):
        obs, info = env.reset(seed=episode)
        bias = info["noise_bias"]["pos"]
        episode_obs = [obs] + [env.step(np.zeros(1))[0] for _ in range(5)]
        biases.append(bias)
        steps.append(np.stack(episode_obs)[:, :3] - bias)       # the per-step part
    biases, steps = np.array(biases), np.concatenate(steps)
    # 1,200 bias draws and 7,200 step draws of std 0.002 each: within 8% and 4%.
    assert np.std(biases) == pytest.approx(0.002, rel=0.08)
    assert np.std(steps) == pytest.approx(0.002, rel=0.04)
    assert abs(np.mean(steps)) < 1e-4
    # Velocity has no systematic part.
    assert np.all(env.reset(seed=1)[1]["noise_bias"]["vel"] == 0)


def test_same_seed_same_noise():
    a, b = noisy(), noisy()
    np.testing.assert_array_equal(a.reset(seed=3)[0], b.reset(seed=3)[0])
    np.testing.assert_array_equal(a.step(np.zeros(1))[0], b.step(np.zeros(1))[0])


def test_quaternion_noise_is_a_rotation_of_that_angle():
    q = perturb_quaternion(np.array([1.0, 0, 0, 0]), np.array([0, 0, 0.1]))
    np.testing.assert_allclose(q, [np.cos(0.05), 0, 0, np.sin(0.05)])
    rng = np.random.default_rng(0)
    q0 = rng.normal(size=(100, 4))
    q0 /= np.linalg.norm(q0, axis=1, keepdims=True)
    r = rng.normal(0, 0.02, (100, 3))
    q1 = perturb_quaternion(q0, r)
    np.testing.assert_allclose(np.linalg.norm(q1, axis=1), 1.0, atol=1e-12)
    # The rotation from q0 to q1 has angle |r|: |<q0, q1>| = cos(|r| / 2).
    np.testing.assert_allclose(np.abs(np.sum(q0 * q1, axis=1)),
                               np.cos(np.linalg.norm(r, axis=1) / 2), atol=1e-12)
    env = noisy()
    obs, _ = env.reset(seed=0)
    assert np.linalg.norm(obs[3:7]) == pytest.approx(1.0)


def test_bad_groups_are_named():
    with pytest.raises(ValueError, match="outside"):
        ObservationNoise(Still(), {"x": NoiseGroup([9], 0.1)})
    with pytest.raises(ValueError, match="fours"):
        NoiseGroup([0, 1, 2], kind="quaternion")


def test_overlapping_groups_are_refused():
    with pytest.raises(ValueError, match="overlap"):
        ObservationNoise(Still(), {"a": NoiseGroup(range(0, 3), 0.1), "b": NoiseGroup([2], 0.1)})
