"""Chunking policies: the protocol, our architectures, checkpoints and input validation."""

import dataclasses
import json
import runpy
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import torch

import tas_sb3
from tas_sb3 import load_chunking_policy
from tas_sb3.chunking import (
    ARCHITECTURES,
    ChunkingPolicy,
    CVAEConfig,
    DiffusionConfig,
    MinMaxNormalizer,
    MLPConfig,
    MLPPolicy,
    TorchChunkingPolicy,
    VQBeTConfig,
    available_checkpoints,
    check_chunk,
    check_chunking_policy,
    sample_chunks,
)
from tas_sb3.chunking.bc import BCConfig, train_bc
from tas_sb3.executors import OpenLoopExecutor

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "custom_policy.py"
OBS_DIM, ACTION_DIM = 6, 2
SMALL = {"mlp": MLPConfig(obs_shape=(OBS_DIM,), action_dim=ACTION_DIM, horizon=8,
                          hidden_dims=(64, 64), dropout=0.0),
         "cvae": CVAEConfig(obs_shape=(OBS_DIM,), action_dim=ACTION_DIM, horizon=8,
                            hidden_dims=(64, 64), latent_dim=4, dropout=0.0),
         "diffusion": DiffusionConfig(obs_shape=(OBS_DIM,), action_dim=ACTION_DIM, horizon=8,
                                      down_dims=(16, 32), step_embed_dim=32,
                                      num_train_timesteps=20, num_inference_steps=5),
         "vqbet": VQBeTConfig(obs_shape=(OBS_DIM,), action_dim=ACTION_DIM, horizon=8,
                              hidden_dims=(64, 64), vq_hidden_dims=(64,), latent_dim=16,
                              codebook_size=8, vq_steps=500, dropout=0.0)}
# BC steps and the mean action error (fraction of the 512 px range) each must get below.
OVERFIT = {"mlp": (1500, 0.01), "cvae": (1500, 0.01), "diffusion": (600, 0.04),
           "vqbet": (1500, 0.02)}


def make_policy(arch: str, seed: int = 0, **overrides) -> TorchChunkingPolicy:
    """The SMALL policy of ``arch``, with config fields replaced by ``overrides``."""
    torch.manual_seed(seed)
    obs_norm = MinMaxNormalizer(np.zeros(OBS_DIM), np.full(OBS_DIM, 10.0))
    act_norm = MinMaxNormalizer(np.zeros(ACTION_DIM), np.full(ACTION_DIM, 512.0))
    # A copy: tests that switch a config field (sample_prior, ...) must not leak it.
    return ARCHITECTURES[arch](dataclasses.replace(SMALL[arch], **overrides), obs_norm, act_norm)


def tiny_demos() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two short episodes along smooth curves; the action is a function of the observation."""
    t = np.concatenate([np.arange(14), np.arange(16)]) / 16.0
    phase = np.repeat([0.0, 2.0], [14, 16])
    obs = 5 + 4 * np.sin(np.arange(1, OBS_DIM + 1) * t[:, None] + phase[:, None])
    actions = 40 * obs[:, :ACTION_DIM] + 5 * obs[:, 2:4]
    return obs.astype(np.float32), actions.astype(np.float32), np.array([14, 30])


def test_user_policy_satisfies_protocol():
    example = runpy.run_path(str(EXAMPLE))
    policy = example["StraightToGoal"]()
    assert isinstance(policy, ChunkingPolicy)
    check_chunking_policy(policy)
    executor = OpenLoopExecutor(policy, n_action_steps=8)
    executor.reset(3)
    actions = executor.act(np.full((3, 20), 100.0), np.ones(3, dtype=bool))
    assert actions.shape == (3, 2)


def test_check_chunking_policy_names_what_is_missing():
    class NoHorizon:
        obs_horizon, action_dim, is_stochastic = 1, 2, False

        def predict_chunk(self, obs):
            return obs

    with pytest.raises(TypeError, match="horizon"):
        check_chunking_policy(NoHorizon())


@pytest.mark.parametrize("arch", sorted(SMALL))
def test_predict_chunk_contract(arch):
    policy = make_policy(arch)
    assert isinstance(policy, ChunkingPolicy)
    obs = np.random.default_rng(0).uniform(0, 10, size=(5, 2, OBS_DIM))
    chunk = policy.predict_chunk(obs)
    assert chunk.shape == (5, 8, ACTION_DIM) and chunk.dtype == np.float32
    torch_chunk = policy.predict_chunk(torch.as_tensor(obs))
    if not policy.is_stochastic:
        np.testing.assert_array_equal(chunk, torch_chunk)
    assert policy.training  # predict_chunk restores the mode it found


@pytest.mark.parametrize("arch, relative", [("cvae", None), ("vqbet", None),
                                             ("diffusion", None), ("diffusion", (0, 1))])
def test_predict_chunks_draws_what_predict_chunk_draws_on_repeated_histories(arch, relative):
    torch.manual_seed(0)
    config = dataclasses.replace(SMALL[arch], relative_to_obs=relative)
    policy = ARCHITECTURES[arch](config, MinMaxNormalizer(np.zeros(OBS_DIM), np.full(OBS_DIM, 10)),
                                 MinMaxNormalizer(np.zeros(ACTION_DIM), np.full(ACTION_DIM, 512)))
    history = np.random.default_rng(1).uniform(0, 10, size=(3, 2, OBS_DIM))
    torch.manual_seed(5)
    chunks = policy.predict_chunks(history, 4)
    torch.manual_seed(5)
    expected = policy.predict_chunk(np.repeat(history, 4, axis=0))
    assert chunks.shape == (3, 4, 8, ACTION_DIM) and chunks.dtype == np.float32
    np.testing.assert_allclose(chunks.reshape(expected.shape), expected, rtol=0, atol=1e-4)
    torch.manual_seed(5)
    np.testing.assert_array_equal(sample_chunks(policy, torch.as_tensor(history), 4), chunks)
    if arch == "diffusion":  # independent draws, not one draw copied
        assert np.abs(chunks[:, 0] - chunks[:, 1]).max() > 1.0
    with pytest.raises(ValueError, match="positive int"):
        policy.predict_chunks(history, 0)


def test_sample_chunks_repeats_each_history_for_a_policy_of_ones_own():
    class Numbered:
        """Row ``r`` of a call gets the chunk ``obs + r / 10`` at every position."""

        obs_horizon, horizon, action_dim, is_stochastic = 1, 3, 1, True

        def __init__(self):
            self.batches: list[int] = []

        def predict_chunk(self, obs_history):
            self.batches.append(len(obs_history))
            rows = obs_history[:, -1, :1] + np.arange(len(obs_history))[:, None] / 10
            return np.repeat(rows[:, None, :], self.horizon, axis=1)

    history = np.array([[[5.0]], [[7.0]]])
    policy = Numbered()
    chunks = sample_chunks(policy, history, 3)
    assert policy.batches == [6] and chunks.shape == (2, 3, 3, 1)
    np.testing.assert_allclose(chunks[..., 0, 0], [[5.0, 5.1, 5.2], [7.3, 7.4, 7.5]])
    with pytest.raises(ValueError, match="positive int"):
        sample_chunks(Numbered(), history, 0)

    class WrongShape(Numbered):
        def predict_chunks(self, obs_history, n):
            return np.zeros((len(obs_history) * n, self.horizon, 1))

    with pytest.raises(ValueError, match=r"predict_chunks returned shape \(6, 3, 1\)"):
        sample_chunks(WrongShape(), history, 3)


def test_relative_actions_round_trip(tmp_path):
    config = MLPConfig(obs_shape=(OBS_DIM,), horizon=8, hidden_dims=(32,),
                       relative_to_obs=(0, 1))
    obs, actions, _ = tiny_demos()
    policy = MLPPolicy(config, MinMaxNormalizer.fit(obs), MinMaxNormalizer.fit(actions))
    history = np.stack([obs[:4], obs[1:5]], axis=1)
    chunks = np.stack([actions[i:i + 8] for i in range(1, 5)])
    policy.fit_normalizers(obs, actions, history, chunks)
    targets = policy.normalize_chunk(history, chunks)
    assert targets.min() >= -1 and targets.max() <= 1 and targets.shape == (4, 8, 2)
    np.testing.assert_allclose(policy.unnormalize_chunk(history, targets), chunks, atol=1e-3)
    # An action equal to the reference obs is a zero offset.
    same = np.broadcast_to(history[:, -1, None, :2], (4, 8, 2))
    np.testing.assert_allclose(policy.offset_normalizer.unnormalize(
        policy.normalize_chunk(history, same)), 0.0, atol=1e-3)
    loaded = load_chunking_policy(policy.save(tmp_path / "rel"))
    np.testing.assert_array_equal(loaded.offset_normalizer.low, policy.offset_normalizer.low)
    policy.eval()
    np.testing.assert_array_equal(loaded.predict_chunk(history), policy.predict_chunk(history))
    with pytest.raises(ValueError, match="relative_to_obs"):
        MLPConfig(obs_shape=(OBS_DIM,), relative_to_obs=(0, OBS_DIM))


@pytest.mark.parametrize("arch", sorted(SMALL))
def test_save_load_gives_identical_chunks(arch, tmp_path):
    policy = make_policy(arch)
    policy.eval()
    obs = np.random.default_rng(1).uniform(0, 10, size=(4, 2, OBS_DIM))
    policy.save(tmp_path / "ckpt", metadata={"task": "toy"})
    loaded = load_chunking_policy(tmp_path / "ckpt")
    assert type(loaded) is type(policy) and loaded.config == policy.config
    assert loaded.metadata == {"task": "toy"}
    torch.manual_seed(3)
    expected = policy.predict_chunk(obs)
    torch.manual_seed(3)
    np.testing.assert_array_equal(loaded.predict_chunk(obs), expected)
    np.testing.assert_array_equal(loaded.action_normalizer.high, policy.action_normalizer.high)


@pytest.mark.parametrize("arch", sorted(SMALL))
def test_overfits_tiny_dataset(arch, tmp_path):
    obs, actions, ends = tiny_demos()
    policy = make_policy(arch)
    steps, tolerance = OVERFIT[arch]
    cfg = BCConfig(steps=steps, batch_size=30, lr=3e-3, warmup_steps=20, ema_decay=None,
                   val_fraction=0.0, eval_every=steps, checkpoint_every=steps, early_step=100)
    trained = train_bc(policy, obs, actions, ends, cfg, tmp_path / "run")
    history = np.stack([obs[np.clip(np.arange(30) - 1, 0, None)], obs], axis=1)
    history[14, 0] = obs[14]  # the second episode starts at 14: its history repeats obs[14]
    chunk = trained.predict_chunk(history)
    error = np.abs(chunk[:, 0] - actions) / 512.0
    assert error.mean() < tolerance, error.mean()


@pytest.mark.parametrize("arch, switch", [("cvae", "sample_prior"), ("vqbet", "sample_codes")])
def test_sampling_bases_are_stochastic_unless_told_not_to(arch, switch):
    policy = make_policy(arch)
    obs = np.ones((64, 2, OBS_DIM))
    assert policy.is_stochastic
    assert not np.array_equal(policy.predict_chunk(obs), policy.predict_chunk(obs))
    setattr(policy.config, switch, False)
    assert not policy.is_stochastic
    np.testing.assert_array_equal(policy.predict_chunk(obs), policy.predict_chunk(obs))


def test_vqbet_without_sampling_decodes_the_most_likely_codes():
    policy = make_policy("vqbet")
    obs = np.ones((64, 2, OBS_DIM))
    policy.config.sample_codes = False
    greedy = policy.predict_chunk(obs)
    # Code logits scaled by 1e6 (the most likely code unchanged): sampling now always draws
    # the most likely code, so it gives the greedy chunk.
    with torch.no_grad():
        for head in policy.code_heads:
            head.weight.mul_(1e6)
            head.bias.mul_(1e6)
    np.testing.assert_array_equal(policy.predict_chunk(obs), greedy)
    policy.config.sample_codes = True
    np.testing.assert_array_equal(policy.predict_chunk(obs), greedy)


def test_wrong_obs_shape_is_a_clear_error():
    policy = make_policy("mlp")
    with pytest.raises(ValueError, match="obs_horizon"):
        policy.predict_chunk(np.zeros((3, OBS_DIM)))
    with pytest.raises(ValueError, match="expected"):
        policy.predict_chunk(np.zeros((3, 2, OBS_DIM + 1)))
    with pytest.raises(ValueError, match="finite"):
        policy.predict_chunk(np.full((1, 2, OBS_DIM), np.nan))


def test_bad_chunks_are_rejected():
    with pytest.raises(ValueError, match="NaN"):
        check_chunk(np.full((1, 4, 2), np.nan), 1, 4, 2)
    with pytest.raises(ValueError, match="expected"):
        check_chunk(np.zeros((1, 3, 2)), 1, 4, 2)

    class ShortChunks:
        obs_horizon, horizon, action_dim, is_stochastic = 1, 4, 2, False

        def predict_chunk(self, obs):
            return np.zeros((len(obs), 3, 2))

    executor = OpenLoopExecutor(ShortChunks(), n_action_steps=2)
    executor.reset(1)
    with pytest.raises(ValueError, match="horizon"):
        executor.act(np.zeros((1, 5)), [True])


def test_cvae_learned_prior_kl_is_the_kl_between_the_two_gaussians(tmp_path):
    policy = make_policy("cvae", prior="learned", kl_weight=0.01)
    obs = torch.rand(16, 2, OBS_DIM) * 2 - 1
    actions = torch.rand(16, 8, ACTION_DIM) * 2 - 1
    features = policy.features(obs)
    mu, logvar = policy.encoder(torch.cat([features, actions.flatten(1)], 1)).chunk(2, 1)
    mu_p, logvar_p = policy.prior_net(features).chunk(2, 1)
    expected = torch.distributions.kl_divergence(
        torch.distributions.Normal(mu, (0.5 * logvar).exp()),
        torch.distributions.Normal(mu_p, (0.5 * logvar_p).exp())).sum(1).mean()
    torch.testing.assert_close(policy.loss(obs, actions)["kl"], expected)
    standard = make_policy("cvae", prior="standard", kl_weight=0.01)
    mu, logvar = standard.encoder(torch.cat([standard.features(obs), actions.flatten(1)],
                                            1)).chunk(2, 1)
    torch.testing.assert_close(standard.loss(obs, actions)["kl"], torch.distributions.kl_divergence(
        torch.distributions.Normal(mu, (0.5 * logvar).exp()),
        torch.distributions.Normal(0.0, 1.0)).sum(1).mean())
    # The mean chunk decodes the prior's mean; without sampling, so does predict_chunk.
    policy.eval()
    history = np.random.default_rng(0).uniform(0, 10, size=(4, 2, OBS_DIM))
    policy.config.sample_prior = False
    chunk = policy.predict_chunk(history)
    with torch.inference_mode():
        norm = torch.as_tensor(policy.obs_normalizer.normalize(history), dtype=torch.float32)
        mean = policy.mean_chunk(norm).numpy()
    np.testing.assert_allclose(policy.action_normalizer.normalize(chunk), mean, atol=1e-5)
    loaded = load_chunking_policy(policy.save(tmp_path / "learned"))
    assert loaded.config.prior == "learned"
    np.testing.assert_array_equal(loaded.predict_chunk(history), chunk)


def test_cvae_learned_prior_samples_both_modes_of_a_bimodal_chunk():
    """Every observation is followed by a chunk of +0.5 or of -0.5, at random: a regressor (and
    a CVAE whose latent collapsed) predicts their mean, 0; the learned prior's samples must land
    on both modes."""
    results = {}
    for prior, kl_weight in (("learned", 0.01), ("standard", 10.0)):
        policy = make_policy("cvae", prior=prior, kl_weight=kl_weight)
        optimizer = torch.optim.Adam(policy.parameters(), lr=3e-3)
        generator = torch.Generator().manual_seed(0)
        for _ in range(600):
            obs = torch.rand(64, 2, OBS_DIM, generator=generator) * 2 - 1
            sign = torch.randint(0, 2, (64, 1, 1), generator=generator) * 2 - 1
            loss = policy.loss(obs, 0.5 * sign * torch.ones(64, 8, ACTION_DIM))["loss"]
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        policy.eval()
        torch.manual_seed(1)
        with torch.inference_mode():
            means = policy.sample(torch.zeros(400, 2, OBS_DIM)).mean(dim=(1, 2))
        results[prior] = [(means > 0.25).float().mean().item(),
                          (means < -0.25).float().mean().item()]
    upper, lower = results["learned"]
    assert 0.25 < upper < 0.75 and 0.25 < lower < 0.75 and upper + lower > 0.8, results
    assert max(results["standard"]) < 0.05, results  # ACT's prior at weight 10: the mean


def test_configs_are_validated():
    with pytest.raises(ValueError, match="horizon"):
        MLPConfig(horizon=0)
    with pytest.raises(ValueError, match="dropout"):
        MLPConfig(dropout=1.5)
    with pytest.raises(ValueError, match="latent_dim"):
        CVAEConfig(latent_dim=0)
    with pytest.raises(ValueError, match="prior must be 'standard' or 'learned'"):
        CVAEConfig(prior="gaussian")
    with pytest.raises(ValueError, match="unknown"):
        MLPConfig.from_dict({"hidden": 3})


def test_corrupt_or_mismatched_checkpoint_is_a_clear_error(tmp_path):
    policy = make_policy("mlp")
    path = policy.save(tmp_path / "ok")
    weights = (path / "model.safetensors").read_bytes()

    (path / "model.safetensors").write_bytes(weights[: len(weights) // 2])
    with pytest.raises(ValueError, match="corrupt"):
        load_chunking_policy(path)
    (path / "model.safetensors").write_bytes(b"\x00" * 64)
    with pytest.raises(ValueError, match="corrupt"):
        load_chunking_policy(path)

    (path / "model.safetensors").write_bytes(weights)
    header = json.loads((path / "config.json").read_text())
    header["config"]["hidden_dims"] = [32, 32]
    (path / "config.json").write_text(json.dumps(header))
    with pytest.raises(ValueError, match="does not match"):
        load_chunking_policy(path)

    header["arch"] = "transformer"
    (path / "config.json").write_text(json.dumps(header))
    with pytest.raises(ValueError, match="unknown architecture"):
        load_chunking_policy(path)
    (path / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="not JSON"):
        load_chunking_policy(path)
    (path / "config.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"config\.json"):
        load_chunking_policy(path)
    with pytest.raises(FileNotFoundError, match="shipped"):
        load_chunking_policy("no-such-checkpoint")


@pytest.mark.parametrize("name", ["pusht-keypoints-mlp", "pusht-keypoints-mlp-noise",
                                  "pusht-keypoints-cvae-standard-prior", "pusht-keypoints-cvae",
                                  "pusht-keypoints-vqbet", "pusht-keypoints-diffusion"])
def test_shipped_checkpoints_load_by_name(name):
    assert name in available_checkpoints()
    policy = load_chunking_policy(name)
    assert policy.metadata["task"] == "pusht-keypoints"
    assert policy.metadata["eval"]["open-loop"]["n_episodes"] >= 500
    chunk = policy.predict_chunk(np.full((3, policy.obs_horizon, 20), 256.0))
    assert chunk.shape == (3, policy.horizon, 2) and policy.horizon in (8, 32)


def test_a_retired_shipped_name_says_what_it_was_renamed():
    from tas_sb3.chunking.policy import RENAMED
    from tas_sb3.tas.agent import available_selectors

    selectors = set(available_selectors())
    for old, new in RENAMED.items():
        assert old not in available_checkpoints() and old not in selectors
        assert new in (selectors if new.endswith("-tas") else available_checkpoints()), new
        load = tas_sb3.load_selector if new.endswith("-tas") else load_chunking_policy
        with pytest.raises(FileNotFoundError, match=f"renamed '{new}'"):
            load(old)
    with pytest.raises(FileNotFoundError) as unknown:
        load_chunking_policy("pusht-keypoints-nope")
    assert "renamed" not in str(unknown.value)


def test_shipped_weak_policies_are_early_checkpoints_of_the_same_network():
    # BID's default weak policy (tas-sb3 eval reads metadata["weak"]): a shipped checkpoint of
    # the same architecture and config, from far earlier in training.
    root = resources.files("tas_sb3") / "assets" / "checkpoints"
    configs = {name: json.loads((root / name / "config.json").read_text())
               for name in available_checkpoints()}
    strong = {name: c for name, c in configs.items() if "weak" in c["metadata"]}
    assert {"pusht-keypoints-diffusion", "pusht-keypoints-cvae",
            "pusht-image-diffusion", "pusht-image-diffusion-16k",
            "pusht-image-vqbet"} <= set(strong)
    for name, config in strong.items():
        weak = configs[config["metadata"]["weak"]]
        assert (weak["arch"], weak["config"]) == (config["arch"], config["config"]), name
        steps = config["metadata"].get("total_steps", config["metadata"]["step"])
        assert weak["metadata"]["step"] <= steps / 4, name


def test_normalizer_min_span_widens_only_nearly_constant_dimensions():
    data = np.array([[0.0, 1.0, 5.0], [0.2, 1.001, 5.0], [0.1, 0.999, 5.0]], np.float32)
    plain = MinMaxNormalizer.fit(data)
    wide = MinMaxNormalizer.fit(data, min_span=0.1)
    np.testing.assert_allclose(wide.low, [0.0, 0.95, 4.95], atol=1e-6)
    np.testing.assert_allclose(wide.high, [0.2, 1.05, 5.05], atol=1e-6)
    # 0.01 off on the nearly constant entry: 10 (of a ±1 range) plain, 0.2 with the floor.
    x = np.array([0.1, 1.01, 5.0], np.float32)
    assert plain.normalize(x)[1] == pytest.approx(10.0, rel=1e-3)
    assert wide.normalize(x)[1] == pytest.approx(0.2, rel=1e-3)
    np.testing.assert_allclose(wide.unnormalize(wide.normalize(x)), x, atol=1e-6)
