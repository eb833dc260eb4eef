"""MuJoCo assembly tasks: reset distributions, the subtask checks against exact geometry (in →
success, 3 mm off the axis → not), the chamfer's reach, the scripted demonstrator (≥ 95% over
50 seeded episodes per task) and how the paper's noise hurts it, and demonstrations the BC
trainer reads."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.env_checker import check_env

import tas_sb3  # noqa: F401  (registers the env ids)
from tas_sb3.chunking import load_chunking_policy
from tas_sb3.cli import main
from tas_sb3.envs import ASSEMBLY_IDS
from tas_sb3.envs.assembly import (
    CLEARANCE,
    PEG_HALF,
    RANDOMIZATION,
    SPECS,
    AssemblyEnv,
    ScriptedAssembler,
    make_noisy,
)
from tas_sb3.tasks import get_task

TASKS = sorted(SPECS)


def run_demo(env, demo, seed):
    obs, _ = env.reset(seed=seed)
    demo.reset(seed)
    for t in range(env.unwrapped.task.max_episode_steps):
        obs, _, terminated, _, info = env.step(demo.act(obs))
        if terminated:
            return info, t + 1
    return info, t + 1


@pytest.mark.parametrize("task", TASKS)
def test_reset_distribution(task):
    env = AssemblyEnv(task)
    spec = env.task
    for seed in range(20):
        obs, info = env.reset(seed=seed)
        for i, part in enumerate(spec.parts):
            pos, quat = obs[7 * i:7 * i + 3], obs[7 * i + 3:7 * i + 7]
            assert np.all(np.abs(pos[:2] - part.home) <= RANDOMIZATION + 1e-3)
            assert pos[2] == pytest.approx(part.half[2], abs=1e-3)      # upright on the table
            np.testing.assert_allclose(quat, [1, 0, 0, 0], atol=1e-6)
        base = 7 * len(spec.parts)
        for i, socket in enumerate(spec.sockets):
            pos = obs[base + 3 * i:base + 3 * i + 3]
            assert np.all(np.abs(pos[:2] - socket.home) <= RANDOMIZATION) and pos[2] == 0
        ee = obs[-7:-4]
        assert ee[2] == pytest.approx(0.2, abs=1e-3) and obs[-1] == pytest.approx(0.072)
        assert info["subtasks_done"] == 0 and not info["is_success"] and not info["grasped"]
    a, _ = env.reset(seed=4)
    b, _ = env.reset(seed=4)
    np.testing.assert_array_equal(a, b)


def seat(env, stage, dx, depth):
    """Put the stage's carried part at ``depth`` of axial overlap with its target, ``dx`` off
    its axis (the target seated first where it is a part: the peg in its socket)."""
    spec = env.task
    if stage.target in env.parts:                     # the cap onto the seated peg
        socket = next(s for s in spec.stages if s.part == stage.target).target
        peg = env.parts[stage.target]
        env.place(stage.target, [*env.pos(socket)[:2], peg.half[2]])
        top = env.pos(stage.target)[2] + peg.half[2]
        half = env.parts[stage.part].half[2]
        xyz = [env.pos(stage.target)[0] + dx, env.pos(stage.target)[1], top - depth + half]
    else:                                             # a peg into a socket
        height = env.sockets[stage.target].height
        half = env.parts[stage.part].half[2]
        xy = env.pos(stage.target)[:2]
        xyz = [xy[0] + dx, xy[1], height - depth + half]
    env.place(stage.part, xyz)


@pytest.mark.parametrize("task", TASKS)
def test_subtask_checks_by_geometry(task):
    env = AssemblyEnv(task)
    for stage in env.task.stages:
        env.reset(seed=0)
        seat(env, stage, 0.0, stage.depth + 0.005)
        assert env.overlap(stage) == pytest.approx(stage.depth + 0.005, abs=1e-9)
        seat(env, stage, 0.0, stage.depth - 0.005)
        assert env.overlap(stage) < stage.depth
        # Over the hole only within the clearance: 0.9 mm off in, 3 mm off out.
        seat(env, stage, CLEARANCE * 0.9, stage.depth + 0.005)
        assert env.overlap(stage) >= stage.depth
        seat(env, stage, 0.003, stage.depth + 0.005)
        assert env.overlap(stage) == -np.inf


@pytest.mark.parametrize("task", TASKS)
def test_subtasks_reward_in_order_and_end_the_episode(task):
    env = AssemblyEnv(task)
    stages = env.task.stages
    env.reset(seed=1)
    hold = np.array([*env.ee_pos, -1.0])
    for k, stage in enumerate(stages):
        seat(env, stage, 0.0, stage.depth + 0.005)
        _, reward, terminated, _, info = env.step(hold)
        assert reward == 1.0 and info["subtasks_done"] == k + 1
        assert terminated == info["is_success"] == (k + 1 == len(stages))


def test_a_later_pair_counts_only_once_the_earlier_one_does():
    env = AssemblyEnv("two-pegs")
    first, second = env.task.stages
    env.reset(seed=1)
    hold = np.array([*env.ee_pos, -1.0])
    seat(env, second, 0.0, 0.025)
    _, reward, terminated, _, info = env.step(hold)
    assert reward == 0 and info["subtasks_done"] == 0 and not terminated
    seat(env, first, 0.0, 0.025)
    _, reward, terminated, _, info = env.step(hold)
    assert reward == 2.0 and info["subtasks_done"] == 2 and terminated


@pytest.mark.parametrize("task", TASKS)
def test_scripted_demonstrator_succeeds_over_50_episodes(task):
    env = AssemblyEnv(task)
    results = [run_demo(env, ScriptedAssembler(task), seed) for seed in range(50)]
    assert sum(info["is_success"] for info, _ in results) >= 48          # ≥ 95%
    assert len({n for _, n in results}) > 15                 # speed, pauses and paths vary


def test_chamfer_guides_a_peg_a_few_mm_off_and_not_one_further():
    env = AssemblyEnv("peg-insertion")
    near = [run_demo(env, ScriptedAssembler(aim_offset=(0.0, -0.004)), s)[0]["is_success"]
            for s in range(4)]
    far = [run_demo(env, ScriptedAssembler(aim_offset=(0.0, -0.008)), s)[0]["is_success"]
           for s in range(4)]
    assert all(near) and not any(far)


def test_the_papers_noise_hurts_the_scripted_demonstrator():
    env = make_noisy("peg-insertion")
    clean = AssemblyEnv("peg-insertion")
    obs, _ = env.reset(seed=3)
    clean_obs, _ = clean.reset(seed=3)
    np.testing.assert_allclose(env.unwrapped.pos("peg"), clean.pos("peg"))   # same true state
    assert not np.allclose(obs[:3], clean_obs[:3])                           # what it sees
    wins = sum(run_demo(env, ScriptedAssembler(), seed)[0]["is_success"] for seed in range(20))
    assert wins <= 15                                 # noise-free: ≥ 48 of 50 (test above)


@pytest.mark.parametrize("name", sorted(ASSEMBLY_IDS))
def test_envs_pass_check_env_and_are_registered(name):
    task, steps = ASSEMBLY_IDS[name]
    check_env(AssemblyEnv(task))
    for env_id in (f"tas_sb3/{name}-v0", f"tas_sb3/{name}Noisy-v0"):
        env = gym.make(env_id)
        assert env.spec.max_episode_steps == steps == SPECS[task].max_episode_steps
        assert env.observation_space.shape == (SPECS[task].obs_dim,)


def test_bad_task_names_say_what_exists():
    with pytest.raises(ValueError, match="peg-and-cap"):
        AssemblyEnv("one-leg")


def test_grasp_holds_the_peg_in_the_fingers():
    env = AssemblyEnv("peg-insertion")
    env.reset(seed=0)
    peg = env.pos("peg")
    grasp = [peg[0], peg[1], peg[2] + PEG_HALF[2] + 0.015]
    for t in range(30):
        env.step(np.array([*grasp[:2], grasp[2] if t > 10 else 0.15, -1.0]))
    for _ in range(8):
        _, _, _, _, info = env.step(np.array([*grasp, 1.0]))
    assert info["grasped"]
    for _ in range(10):
        env.step(np.array([grasp[0], grasp[1], 0.2, 1.0]))
    assert env.pos("peg")[2] > PEG_HALF[2] + 0.05                    # lifted with the hand


def test_collected_demos_train_a_base(tmp_path):
    out = tmp_path / "demos.npz"
    assert main(["collect", "--env", "two-pegs", "--episodes", "2", "--out", str(out)]) == 0
    with np.load(out) as data:
        assert data["obs"].shape[1] == SPECS["two-pegs"].obs_dim
        assert data["action"].shape[1] == 4 and len(data["episode_ends"]) == 2
    for task in TASKS:
        assert len(get_task(task).load_demos().episode_ends) == 50
    assert main(["bc", "--env", "two-pegs", "--arch", "mlp", "--steps", "20",
                 "--data", str(out), "--out", str(tmp_path / "bc"),
                 "--hyperparams", "horizon:16"]) == 0
    exported = [p for p in (tmp_path / "bc").rglob("config.json")
                if json.loads(p.read_text()).get("arch") == "mlp"]
    policy = load_chunking_policy(exported[0].parent)
    assert policy.config.obs_shape == (SPECS["two-pegs"].obs_dim,) and policy.action_dim == 4


def test_rgb_array_frames_show_the_scene():
    # A subprocess: MUJOCO_GL must be set before MuJoCo picks its GL backend.
    import os
    import subprocess
    import sys

    code = ("import numpy as np; from tas_sb3.envs.assembly import AssemblyEnv; "
            "e = AssemblyEnv('two-pegs', render_mode='rgb_array'); e.reset(seed=0); "
            "a = e.render(); e.step(np.array([0.1, 0.1, 0.1, 1.0])); b = e.render(); "
            "print(a.shape, a.dtype, int(np.abs(a.astype(int) - b).sum() > 0))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "MUJOCO_GL": "egl"}, timeout=120)
    if out.returncode != 0 and ("EGL" in out.stderr or "GL" in out.stderr):
        pytest.skip(f"no headless GL here: {out.stderr.strip().splitlines()[-1]}")
    assert out.stdout.split() == ["(240,", "320,", "3)", "uint8", "1"], out.stderr
    assert AssemblyEnv("two-pegs").render() is None                 # no render_mode


SHIPPED_BASES = [(f"{task}-mlp", task) for task in TASKS] + [
    (f"{task}-diffusion", task) for task in TASKS] + [  # then those cloned under noise
    ("peg-and-cap-noisy-mlp", "peg-and-cap-noisy"), ("two-pegs-noisy-mlp", "two-pegs-noisy"),
    ("peg-insertion-noisy-diffusion", "peg-insertion-noisy"),
    ("peg-and-cap-noisy-diffusion", "peg-and-cap-noisy"),
    ("two-pegs-noisy-diffusion", "two-pegs-noisy")]


@pytest.mark.parametrize(("name", "task"), SHIPPED_BASES)
def test_shipped_bases_fit_their_tasks(name, task):
    policy = load_chunking_policy(name)
    spec = SPECS[task.removesuffix("-noisy")]
    assert policy.config.obs_shape == (spec.obs_dim,) and policy.action_dim == 4
    assert policy.metadata["task"] == task
    obs, _ = AssemblyEnv(spec).reset(seed=0)
    torch.manual_seed(0)  # the diffusion bases sample
    chunk = policy.predict_chunk(np.stack([obs, obs])[None])
    assert chunk.shape == (1, policy.horizon, 4) and np.all(np.isfinite(chunk))
    # Its first targets lead the hand toward the first part to grasp.
    part = obs[:3]
    assert np.linalg.norm(chunk[0, 8, :2] - part[:2]) < np.linalg.norm(obs[-7:-5] - part[:2])


@pytest.mark.parametrize(("name", "base", "env_id"), [
    ("peg-insertion-noisy-mlp-tas", "peg-insertion-mlp", "tas_sb3/PegInsertionNoisy-v0"),
    ("peg-and-cap-noisy-mlp-tas", "peg-and-cap-noisy-mlp", "tas_sb3/PegAndCapNoisy-v0"),
    ("two-pegs-noisy-mlp-tas", "two-pegs-noisy-mlp", "tas_sb3/TwoPegsNoisy-v0"),
    ("peg-insertion-noisy-diffusion-tas", "peg-insertion-noisy-diffusion",
     "tas_sb3/PegInsertionNoisy-v0"),
    ("two-pegs-noisy-diffusion-tas", "two-pegs-noisy-diffusion", "tas_sb3/TwoPegsNoisy-v0")])
def test_shipped_noisy_selectors_load_and_play(name, base, env_id):
    from tas_sb3.evaluation import evaluate
    from tas_sb3.tas.agent import load_selector

    agent = load_selector(name)
    assert agent.base.metadata["name"] == base and agent.k == 8
    assert agent.config.env == env_id
    cap = SPECS[agent.base.metadata["task"].removesuffix("-noisy")].max_episode_steps
    result = evaluate(agent.executor(), agent.make_env, 2, n_envs=2, base_seed=300000,
                      progress=False)
    # Contact physics amplifies float differences between batch sizes and CPUs, so the
    # recorded per-episode outcomes are not replayed exactly; the episodes run to their end.
    assert all(e.success or e.length == cap for e in result.episodes)
    assert result.summary()["n_episodes"] == 2


def test_a_custom_spec_is_a_task_with_the_same_machinery():
    from tas_sb3.envs.assembly import AssemblySpec, Part, Socket, Stage, collect_demos

    spec = AssemblySpec("peg-far", parts=(Part("peg", PEG_HALF, home=(-0.12, 0.08)),),
                        sockets=(Socket("socket", home=(0.14, -0.08)),),
                        stages=(Stage("peg", "socket"),), max_episode_steps=250)
    check_env(AssemblyEnv(spec))
    demos = collect_demos(spec, n_episodes=3)
    assert len(demos["episode_ends"]) == 3 and demos["attempts"] <= 4
    with pytest.raises(ValueError, match="unknown part"):
        AssemblyEnv(AssemblySpec("bad", spec.parts, spec.sockets, (Stage("peg", "hole"),), 10))
    two = (*spec.parts, Part("peg2", PEG_HALF, home=(-0.12, -0.08)))
    with pytest.raises(ValueError, match="exactly one"):
        AssemblyEnv(AssemblySpec("bad", two, spec.sockets, (Stage("peg", "peg2"),), 10))
