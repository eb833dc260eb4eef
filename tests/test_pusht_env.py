"""PushTEnv: spaces, checkers, seeding, resets, reward rule and argument errors."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import tas_sb3  # noqa: F401  (registers tas_sb3/PushT-v0)
from tas_sb3.envs import PushTEnv
from tas_sb3.envs.pusht import OBS_TYPES
from tas_sb3.envs.pusht_geometry import BLOCK_CENTER_OF_GRAVITY, GOAL_POSE

SHAPES = {"state": (5,), "keypoints": (20,), "pixels": (96, 96, 3),
          "pixels_agent_pos_flat": (96 * 96 * 3 + 2,)}


@pytest.mark.parametrize("obs_type", OBS_TYPES)
def test_make_spaces_and_observations(obs_type):
    env = gym.make("tas_sb3/PushT-v0", obs_type=obs_type)
    assert env.spec.max_episode_steps == 300
    assert env.action_space.shape == (2,) and env.action_space.dtype == np.float32
    assert env.action_space.low.min() == 0 and env.action_space.high.max() == 512
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space
    if obs_type == "pixels_agent_pos":
        assert obs["pixels"].shape == (96, 96, 3) and obs["pixels"].dtype == np.uint8
        assert obs["agent_pos"].shape == (2,)
    else:
        assert obs.shape == SHAPES[obs_type]
    obs, reward, _, truncated, info = env.step(env.action_space.sample())
    assert obs in env.observation_space
    assert set(info) >= {"coverage", "is_success", "n_contacts", "agent_pos"}
    assert info["agent_pos"].shape == (2,)
    assert 0.0 <= reward <= 1.0 and not truncated


@pytest.mark.parametrize("obs_type", OBS_TYPES)
def test_gymnasium_and_sb3_checkers(obs_type):
    with warnings.catch_warnings():
        # both checkers only recommend a [-1, 1] action box; PushT's is pixel targets [0, 512]
        warnings.filterwarnings("ignore", message=".*symmetric and normalized.*")
        env = gym.make("tas_sb3/PushT-v0", obs_type=obs_type, render_mode="rgb_array")
        check_env(env.unwrapped, skip_render_check=False)
        sb3_check_env(PushTEnv(obs_type=obs_type))


def _rollout(seed: int, n: int = 20) -> np.ndarray:
    env = gym.make("tas_sb3/PushT-v0", obs_type="keypoints")
    obs, _ = env.reset(seed=seed)
    actions = np.random.default_rng(seed).uniform(0, 512, size=(n, 2)).astype(np.float32)
    return np.stack([obs] + [env.step(a)[0] for a in actions])


def test_seeding_is_deterministic():
    np.testing.assert_array_equal(_rollout(7), _rollout(7))
    assert not np.array_equal(_rollout(7)[0], _rollout(8)[0])


def test_reset_distribution():
    env = PushTEnv()
    c = np.array(BLOCK_CENTER_OF_GRAVITY)
    for seed in range(50):
        ax, ay, bx, by, angle = env.reset(seed=seed)[0].astype(np.float64)
        assert ax.is_integer() and ay.is_integer() and 50 <= min(ax, ay) <= max(ax, ay) <= 450
        assert 0 <= angle < 2 * np.pi
        # the integer block position was set before the angle, which turned the block about
        # its centre of gravity; undo that turn to recover the integer
        rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
        origin = np.array([bx, by]) - c + rot @ c
        np.testing.assert_allclose(origin, np.round(origin), atol=1e-3)
        assert origin.min() >= 100 and origin.max() <= 400


def test_reset_to_state_is_exact():
    env = PushTEnv()
    rng = np.random.default_rng(0)
    for _ in range(100):
        state = np.concatenate([rng.uniform(20, 490, 4), rng.uniform(0, 2 * np.pi, 1)])
        state = state.astype(np.float32)
        obs, _ = env.reset(options={"reset_to_state": state})
        np.testing.assert_array_equal(obs, state)


def test_reward_and_termination_at_goal():
    env = gym.make("tas_sb3/PushT-v0")
    gx, gy, ga = GOAL_POSE
    env.reset(options={"reset_to_state": [40.0, 40.0, gx, gy, ga]})
    _, reward, terminated, _, info = env.step(np.array([40.0, 40.0], np.float32))
    assert info["coverage"] == pytest.approx(1.0) and reward == pytest.approx(1.0)
    assert terminated and info["is_success"]
    env.reset(options={"reset_to_state": [40.0, 40.0, gx + 2.0, gy, ga]})
    _, reward, terminated, _, info = env.step(np.array([40.0, 40.0], np.float32))
    assert info["coverage"] == pytest.approx(0.9468, abs=1e-3)
    assert reward == pytest.approx(info["coverage"] / 0.95)
    assert not terminated and not info["is_success"]


def test_agent_position_tracked_exactly():
    """The env tracks the kinematic agent in Python floats; pymunk must agree bit for bit."""
    env = PushTEnv()
    env.reset(seed=3)
    for a in np.random.default_rng(3).uniform(0, 512, size=(30, 2)):
        env.step(a)
        assert tuple(env._agent.position) == (env._px, env._py)


def _public_api_step(env: PushTEnv, action: np.ndarray) -> tuple[float, float, float]:
    """One control step through pymunk's public API (Body.velocity, Space.step), as the env
    stepped before it called chipmunk directly; returns the block pose."""
    from tas_sb3.envs.pusht import _KP, _KV, _SIM_DT, _SUBSTEPS

    agent = env._agent
    vx, vy = agent.velocity
    px, py = agent.position
    for _ in range(_SUBSTEPS):
        vx += (_KP * (action[0] - px) + _KV * (0.0 - vx)) * _SIM_DT
        vy += (_KP * (action[1] - py) + _KV * (0.0 - vy)) * _SIM_DT
        agent.velocity = (vx, vy)
        env._space.step(_SIM_DT)
        px, py = agent.position
    return (*env._block.position, env._block.angle)


def test_direct_chipmunk_substeps_equal_pymunks_public_api():
    fast, slow = PushTEnv(), PushTEnv()
    fast.reset(seed=5)
    slow.reset(seed=5)
    # Aim at the block, so that most steps push it (contacts, the costly part of the physics).
    rng = np.random.default_rng(5)
    pushed = 0
    for _ in range(150):
        target = np.array(fast._block.position) + rng.normal(0, 40, 2)
        target = np.clip(target, 0, 512)
        fast.step(target)
        pushed += fast._n_contacts > 0
        assert (*fast._block.position, fast._block.angle) == _public_api_step(slow, target)
        assert tuple(fast._agent.position) == tuple(slow._agent.position)
    assert pushed > 50


@pytest.mark.parametrize(
    ("action", "match"),
    [
        (np.array([np.nan, 1.0]), "finite"),
        (np.array([1.0, np.inf]), "finite"),
        (np.zeros(3), r"shape \(2,\)"),
        (np.zeros((1, 2)), r"shape \(2,\)"),
        (["a", "b"], "numeric"),
    ],
)
def test_bad_actions_raise(action, match):
    env = PushTEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(action)


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"reset_to_state": [1.0, 2.0, 3.0]}, "5 numbers"),
        ({"reset_to_state": [1.0, 2.0, 3.0, 4.0, np.nan]}, "finite"),
        ({"reset_to_state": ["x", 2.0, 3.0, 4.0, 5.0]}, "5 numbers"),
        ({"reset_to_state": np.zeros((5, 1))}, "5 numbers"),
        ({"reset_state": [1.0, 2.0, 3.0, 4.0, 5.0]}, "unknown reset options"),
    ],
)
def test_bad_reset_options_raise(options, match):
    with pytest.raises(ValueError, match=match):
        PushTEnv().reset(options=options)


def test_bad_constructor_arguments_raise():
    with pytest.raises(ValueError, match="obs_type"):
        PushTEnv(obs_type="rgb")
    with pytest.raises(ValueError, match="render_mode"):
        PushTEnv(render_mode="human")


def test_render_returns_canvas():
    env = PushTEnv(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (512, 512, 3) and frame.dtype == np.uint8
    assert PushTEnv().render() is None


def test_replay_command(capsys):
    from tas_sb3.cli import main

    assert main(["replay", "3", "--steps", "5"]) == 0
    out = capsys.readouterr().out
    assert "block error" in out and "final coverage" in out
    assert main(["replay", "999"]) == 2
    assert "out of range" in capsys.readouterr().out


@pytest.mark.parametrize("obs_type", ["state", "keypoints"])
def test_observations_stay_in_space_when_pushed_hard(obs_type):
    # Bang-bang targets tunnel the block through the thin walls (as in the original): keypoints
    # leave [0, 512]. The observation space must still contain every observation.
    env = gym.make("tas_sb3/PushT-v0", obs_type=obs_type).unwrapped
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    left_canvas = False
    for t in range(100):
        a = rng.choice([0.0, 512.0], size=2) if t % 2 else rng.uniform(0, 512, 2)
        obs = env.step(a.astype(np.float32))[0]
        assert env.observation_space.contains(obs), (t, obs)
        left_canvas |= bool(obs[:-1].min() < 0 or obs[:-1].max() > 512)
    assert left_canvas
