"""Selector policies: masking, learning a toy task, save/load, aliases and input frames."""

import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from sb3_contrib import MaskablePPO
from stable_baselines3 import A2C, PPO
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.vec_env import DummyVecEnv
from torch.nn import functional as F

import tas_sb3  # the policy aliases, and load_selector
from tas_sb3 import (
    CandidateFrame,
    ExplicitMLPSelectorPolicy,
    ImplicitMLPSelectorPolicy,
    MinMaxNormalizer,
    TASPolicy,
    TASVecEnvWrapper,
    TASWrapper,
)
from tas_sb3.envs.toy import ChunkPositionEnv, StepStampChunkPolicy
from tas_sb3.tas.policies import MaskableTASPolicy, SelectorInputs

K = 6
POLICIES = ["TASPolicy", "ImplicitMLPSelectorPolicy", "ExplicitMLPSelectorPolicy"]


def make_venv(n_envs: int = 8) -> TASVecEnvWrapper:
    return TASVecEnvWrapper(DummyVecEnv([ChunkPositionEnv] * n_envs),
                            StepStampChunkPolicy(horizon=10), k=K)


def test_aliases():
    assert PPO.policy_aliases["TASPolicy"] is TASPolicy
    assert A2C.policy_aliases["ImplicitMLPSelectorPolicy"] is ImplicitMLPSelectorPolicy
    assert PPO.policy_aliases["ExplicitMLPSelectorPolicy"] is ExplicitMLPSelectorPolicy
    assert MaskablePPO.policy_aliases["TASPolicy"] is MaskableTASPolicy


@pytest.mark.parametrize("name", POLICIES)
def test_masked_candidates_get_zero_probability(name):
    venv = make_venv(2)
    model = PPO(name, venv, n_steps=8, batch_size=16, seed=0)
    obs = venv.reset()  # only candidate 0 exists
    venv.step(np.array([0, 0]))
    obs, *_ = venv.step(np.array([1, 0]))  # now 0..2 exist
    obs_t, _ = model.policy.obs_to_tensor(obs)
    probs = model.policy.get_distribution(obs_t).distribution.probs
    assert torch.all(probs[:, 3:] == 0) and torch.allclose(probs.sum(1), torch.ones(2))
    actions, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, probs.argmax(1).numpy())
    values, _, entropy = model.policy.evaluate_actions(obs_t, torch.tensor([0, 2]))
    assert values.shape == (2, 1) and torch.all(torch.isfinite(entropy))
    model.learn(16)  # one update through the hooks


def test_ppo_tas_policy_learns_the_rewarded_index():
    venv = make_venv()
    model = PPO("TASPolicy", venv, n_steps=32, batch_size=64, n_epochs=4, learning_rate=3e-3,
                seed=1).learn(8_000)
    obs = venv.reset()
    correct = valid = 0
    for _ in range(100):
        actions, _ = model.predict(obs, deterministic=True)
        target_valid = obs["mask"][:, 3] > 0  # ChunkPositionEnv rewards index 3, valid from t=3
        obs, _, _, infos = venv.step(actions)
        executed = np.array([info["tas_index"] for info in infos])
        correct += np.sum((executed == 3) & target_valid)
        valid += target_valid.sum()
    assert correct / valid > 0.9


def test_save_load_round_trip(tmp_path):
    base = StepStampChunkPolicy(horizon=10,
                                action_normalizer=MinMaxNormalizer(np.zeros(2), np.array([20, 9])))
    venv = TASVecEnvWrapper(DummyVecEnv([ChunkPositionEnv] * 2), base, k=K)
    frame = venv.candidate_frame((0, 1), scale=2.0)
    kwargs = {"candidate_frame": frame, "selector_kwargs": {"temperature": 0.2, "embed_dim": 16},
              "net_arch": {"pi": [32], "vf": [16]}}
    model = PPO("TASPolicy", venv, n_steps=8, batch_size=16, policy_kwargs=kwargs, seed=0)
    model.learn(16)
    model.save(tmp_path / "tas")
    loaded = PPO.load(tmp_path / "tas", env=venv)
    assert isinstance(loaded.policy, TASPolicy)
    assert loaded.policy.candidate_frame == frame
    assert loaded.policy.selector.temperature == 0.2
    obs = venv.reset()
    for _ in range(5):
        obs_t, _ = model.policy.obs_to_tensor(obs)
        torch.testing.assert_close(model.policy.get_distribution(obs_t).distribution.probs,
                                   loaded.policy.get_distribution(obs_t).distribution.probs)
        obs, *_ = venv.step(model.predict(obs)[0])


@pytest.mark.parametrize("policy", ["TASPolicy", "ImplicitMLPSelectorPolicy",
                                    "ExplicitMLPSelectorPolicy"])
def test_fast_predict_gives_what_sb3s_predict_gives(policy):
    venv = make_venv(3)
    model = PPO(policy, venv, n_steps=8, batch_size=8, seed=0)
    model.learn(24)                                      # leaves training mode on
    obs = venv.reset()
    for t in range(6):
        if t == 2:
            partly_masked = obs                          # 3 of the K candidates exist
        fast, _ = model.policy.predict(obs, deterministic=True)
        generic, _ = ActorCriticPolicy.predict(model.policy, obs, deterministic=True)
        np.testing.assert_array_equal(fast, generic)
        one = {key: value[1] for key, value in obs.items()}
        single, _ = model.policy.predict(one, deterministic=True)
        assert single.shape == () and single == fast[1]
        obs, *_ = venv.step(fast)
    # Sampled actions follow SB3's distribution (a different random stream): the frequencies
    # of 4,000 draws per env against the softmax of the masked logits.
    draws, obs = 4000, partly_masked
    assert obs["mask"].sum(axis=1).tolist() == [3, 3, 3]
    many = {key: np.repeat(value, draws, axis=0) for key, value in obs.items()}
    torch.manual_seed(0)
    sampled, _ = model.policy.predict(many, deterministic=False)
    with torch.no_grad():
        dist = model.policy.get_distribution(model.policy.obs_to_tensor(obs)[0])
        probs = dist.distribution.probs.numpy()
    for env in range(len(probs)):
        counts = np.bincount(sampled[env * draws:(env + 1) * draws], minlength=K) / draws
        np.testing.assert_allclose(counts, probs[env], atol=0.03)
        assert np.all(counts[obs["mask"][env] == 0] == 0)


def test_maskable_ppo_with_selector_and_stock_policies():
    MaskablePPO("TASPolicy", make_venv(2), n_steps=16, batch_size=16, seed=0).learn(32)
    env = TASWrapper(ChunkPositionEnv(), StepStampChunkPolicy(), k=4)
    MaskablePPO("MultiInputPolicy", env, n_steps=16, batch_size=16, seed=0).learn(32)


def test_a2c():
    A2C("ImplicitMLPSelectorPolicy", make_venv(2), n_steps=4, seed=0).learn(16)


def test_candidate_frame_offsets_from_a_normalized_reference():
    # Candidates in normalized units of [0, 10]; the reference, obs[2] and obs[0], in env units.
    base = StepStampChunkPolicy(action_normalizer=MinMaxNormalizer(np.zeros(2), np.full(2, 10.)))
    frame = CandidateFrame.for_base(base, reference_indices=(2, 0), scale=2.5)
    assert frame.scale == pytest.approx((0.5, 0.5))
    space = spaces.Dict({"obs": spaces.Box(-1, 1, (3,)), "candidates": spaces.Box(-1, 1, (2, 2)),
                         "mask": spaces.Box(0, 1, (2,))})
    inputs = SelectorInputs(space, frame)
    obs = {"obs": torch.tensor([[5.0, 0.0, 7.5]]),            # reference [7.5, 5] -> [0.5, 0]
           "candidates": torch.tensor([[[1.0, -1.0], [9.0, 9.0]]]),
           "mask": torch.tensor([[1.0, 0.0]])}
    np.testing.assert_allclose(inputs(obs)[0].numpy(), [5, 0, 7.5, 1, -2, 0, 0, 1, 0])


def test_candidate_frame_leaves_a_dimension_without_reference_as_it_is():
    # A gripper-like second dimension (-1): only scaled; the first is offset from obs[1].
    base = StepStampChunkPolicy(action_normalizer=MinMaxNormalizer(np.zeros(2), np.full(2, 10.)))
    frame = CandidateFrame.for_base(base, reference_indices=(1, -1), scale=(2.5, 5.0))
    space = spaces.Dict({"obs": spaces.Box(-1, 1, (2,)), "candidates": spaces.Box(-1, 1, (1, 2)),
                         "mask": spaces.Box(0, 1, (1,))})
    inputs = SelectorInputs(space, frame)
    obs = {"obs": torch.tensor([[9.0, 7.5]]),                 # reference obs[1] = 7.5 -> 0.5
           "candidates": torch.tensor([[[1.0, 1.0]]]), "mask": torch.tensor([[1.0]])}
    # (1 - 0.5) / 0.5 = 1 and (1 - 0) / 1 = 1, in normalized units (scales 2.5 / 5 of 10 / 2).
    np.testing.assert_allclose(inputs(obs)[0].numpy(), [9, 7.5, 1, 1, 1])


def test_selector_tanh_is_torchs_tanh_with_and_without_autograd():
    from tas_sb3.tas.policies import _Tanh

    x = torch.linspace(-30, 30, 100_001)
    with torch.no_grad():
        torch.testing.assert_close(_Tanh()(x), torch.tanh(x), rtol=0, atol=2e-7)
    x = x.requires_grad_()
    y = _Tanh()(x)
    torch.testing.assert_close(y, torch.tanh(x), rtol=0, atol=2e-7)
    (grad,) = torch.autograd.grad(y, x, torch.linspace(-1, 1, 100_001))
    (expected,) = torch.autograd.grad(torch.tanh(x), x, torch.linspace(-1, 1, 100_001))
    torch.testing.assert_close(grad, expected, rtol=0, atol=1e-6)
    # A selector gives the same logits in a rollout (no autograd) as in its update.
    model = PPO("TASPolicy", make_venv(2), n_steps=8, batch_size=8, seed=0)
    assert any(isinstance(m, _Tanh) for m in model.policy.selector.modules())
    assert not any(isinstance(m, _Tanh) for m in model.policy.value_net.modules())
    venv = model.get_env()
    obs, _ = model.policy.obs_to_tensor(venv.reset())
    with torch.no_grad():
        rollout = model.policy.selector_logits(obs)
    torch.testing.assert_close(model.policy.selector_logits(obs), rollout, rtol=0, atol=1e-5)


def _layerwise_logits(policy, obs) -> torch.Tensor:
    """A selector's logits computed as its modules define them, layer by layer (the rollout
    path folds them; see ``_MLP._folded_forward``), with torch's own cosine similarity."""
    def run(mlp, x):
        for layer in mlp:
            x = layer.forward(x)
        return x

    batch = policy.pi_features_extractor.inputs(obs)
    selector = policy.selector
    if hasattr(selector, "action_encoder"):
        keys = run(selector.action_encoder, batch.candidates)
        query = run(selector.state_encoder, batch.features)
        logits = F.cosine_similarity(keys, query[:, None], dim=-1) / selector.temperature
    elif hasattr(selector, "scorer"):
        context = batch.features[:, None].expand(-1, batch.candidates.shape[1], -1)
        logits = run(selector.scorer, torch.cat([context, batch.candidates], -1)).squeeze(-1)
    else:
        logits = run(selector.net, batch.features)
    return logits.masked_fill(batch.masked, -1e8)


@pytest.mark.parametrize("name", POLICIES)
def test_rollout_logits_equal_the_layerwise_ones_bit_for_bit(name):
    # Without autograd the selectors fold tanh's powers of two into their weights: the same
    # bits, so shipped selectors choose exactly as when their results were recorded; and
    # after an update (new weights) the folded weights follow.
    model = PPO(name, make_venv(8), n_steps=16, batch_size=64, n_epochs=1, seed=0,
                policy_kwargs={"net_arch": [32, 32]})
    policy = model.policy
    obs, _ = policy.obs_to_tensor(model.get_env().reset())
    with torch.no_grad():  # weights of every size, not only the init's
        for param in policy.selector.parameters():
            param.add_(0.3 * torch.randn_like(param))
    for _ in range(2):
        with torch.no_grad():
            folded, layerwise = policy.selector_logits(obs), _layerwise_logits(policy, obs)
        assert torch.equal(folded, layerwise)
        before = [p.detach().clone() for p in policy.selector.parameters()]
        model.learn(128)  # PPO's optimizer steps change the weights in place
        after = list(policy.selector.parameters())
        assert not all(torch.equal(a, b) for a, b in zip(before, after, strict=True))


def test_a_shipped_selector_rolls_out_on_pusht_exactly_as_layer_by_layer():
    agent = tas_sb3.load_selector("pusht-keypoints-mlp-tas")
    policy = agent.model.policy
    venv = agent.wrap(DummyVecEnv([lambda: gym.make("tas_sb3/PushT-v0",
                                                    obs_type="keypoints")] * 8))
    venv.seed(0)
    obs = venv.reset()
    for _ in range(24):
        tensors = {key: torch.as_tensor(value) for key, value in obs.items()}
        with torch.inference_mode():
            logits = _layerwise_logits(policy, tensors)
            assert torch.equal(policy.selector_logits(tensors), logits)
        actions, _ = policy.predict(obs, deterministic=True)
        np.testing.assert_array_equal(actions, logits.argmax(-1).numpy())
        obs, *_ = venv.step(actions)


def test_training_cosine_is_torchs_cosine_similarity():
    from tas_sb3.tas.policies import _cosine

    generator = torch.Generator().manual_seed(0)
    keys = torch.randn(32, 8, 16, generator=generator) * torch.logspace(-3, 3, 8)[:, None]
    keys[0, 0] = 0.0  # a zero key: cosine 0 and a finite gradient, as torch's
    query = torch.randn(32, 16, generator=generator)
    keys.requires_grad_(), query.requires_grad_()
    ours, theirs = _cosine(keys, query), F.cosine_similarity(keys, query[:, None], dim=-1)
    torch.testing.assert_close(ours, theirs, rtol=0, atol=3e-7)
    weights = torch.randn(32, 8, generator=generator)
    for a, b in zip(torch.autograd.grad((ours * weights).sum(), (keys, query)),
                    torch.autograd.grad((theirs * weights).sum(), (keys, query)), strict=True):
        assert torch.isfinite(a).all()
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


def test_candidate_frame_repeats_the_obs_bounds_over_an_obs_history():
    base = StepStampChunkPolicy(obs_horizon=3)
    base.obs_normalizer = MinMaxNormalizer(np.array([0.0, -1.0]), np.array([4.0, 1.0]))
    frame = CandidateFrame.for_base(base, (0, -1), 1.0, normalize_obs=True, obs_history=True)
    assert frame.obs_low == (0, -1) * 3 and frame.obs_high == (4, 1) * 3
    assert frame.reference_indices == (0, -1)  # the newest observation comes first
    assert CandidateFrame.for_base(base, None, 1.0, normalize_obs=True).obs_low == (0, -1)


def test_reference_mask_is_rebuilt_not_saved_and_old_saves_load():
    base = StepStampChunkPolicy(action_normalizer=MinMaxNormalizer(np.zeros(2), np.full(2, 10.)))
    frame = CandidateFrame.for_base(base, reference_indices=(1, -1), scale=1.0)
    space = spaces.Dict({"obs": spaces.Box(-1, 1, (2,)), "candidates": spaces.Box(-1, 1, (1, 2)),
                         "mask": spaces.Box(0, 1, (1,))})
    inputs = SelectorInputs(space, frame)
    saved = inputs.state_dict()
    assert "reference_mask" not in saved
    # A state dict from a version that saved it loads strictly, keeping the frame's own mask.
    inputs.load_state_dict({**saved, "reference_mask": torch.zeros(2)})
    assert inputs.reference_mask.tolist() == [1.0, 0.0]


def test_selector_inputs_follow_loaded_bounds_and_pickle():
    # The fused maps are derived from the saved buffers: loading other bounds changes them.
    base = StepStampChunkPolicy(action_normalizer=MinMaxNormalizer(np.zeros(2), np.full(2, 10.)))
    frame = CandidateFrame.for_base(base, reference_indices=(0, 1), scale=5.0)
    space = spaces.Dict({"obs": spaces.Box(-1, 1, (2,)), "candidates": spaces.Box(-1, 1, (1, 2)),
                         "mask": spaces.Box(0, 1, (1,))})
    inputs = SelectorInputs(space, frame)
    obs = {"obs": torch.tensor([[5.0, 5.0]]), "candidates": torch.tensor([[[0.0, 0.0]]]),
           "mask": torch.tensor([[1.0]])}
    np.testing.assert_allclose(inputs(obs)[0, 2:4].numpy(), [0, 0], atol=1e-6)  # 5 -> 0
    state = inputs.state_dict()
    state["reference_low"] = torch.full((2,), 5.0)           # now 5 is the low end: -1
    inputs.load_state_dict(state)
    np.testing.assert_allclose(inputs(obs)[0, 2:4].numpy(), [1, 1], atol=1e-6)  # (0 + 1) / 1
    copy = pickle.loads(pickle.dumps(inputs))
    torch.testing.assert_close(copy(obs), inputs(obs))


def test_same_flag_follows_the_previous_index():
    venv = make_venv(1)
    model = PPO("TASPolicy", venv, n_steps=8, batch_size=8, seed=0)
    venv.reset()
    obs, *_ = venv.step(np.array([0]))
    obs, *_ = venv.step(np.array([1]))
    obs_t, _ = model.policy.obs_to_tensor(obs)
    batch = model.policy.features_extractor.inputs(obs_t)
    cands = batch.candidates
    assert cands.shape == (1, K, 3) and cands[0, :, 2].tolist() == [0, 0, 1, 0, 0, 0]
    assert batch.masked[0].tolist() == [False, False, False, True, True, True]
    # The flat features (what the state encoder and the value net read) hold the same
    # candidates, mask and previous index, in the layout's order.
    flat = model.policy.extract_features(obs_t)
    torch.testing.assert_close(flat, batch.features)
    obs_dim = flat.shape[1] - 4 * K
    torch.testing.assert_close(flat[:, obs_dim:obs_dim + 2 * K].reshape(1, K, 2), cands[..., :2])
    assert flat[0, obs_dim + 2 * K:obs_dim + 3 * K].tolist() == [1, 1, 1, 0, 0, 0]
    assert flat[0, obs_dim + 3 * K:].tolist() == [0, 1, 0, 0, 0, 0]


def test_bad_arguments():
    venv = make_venv(1)
    with pytest.raises(TypeError, match="TAS observation"):
        PPO("TASPolicy", DummyVecEnv([ChunkPositionEnv]))
    with pytest.raises(TypeError, match="candidate_frame"):
        PPO("TASPolicy", venv, policy_kwargs={"features_extractor_kwargs": {}})
    with pytest.raises(ValueError, match="temperature"):
        PPO("TASPolicy", venv, policy_kwargs={"selector_kwargs": {"temperature": 0.0}})
    with pytest.raises(ValueError, match="reference_indices"):
        PPO("TASPolicy", venv,
            policy_kwargs={"candidate_frame": CandidateFrame(reference_indices=(0,))})
    with pytest.raises(ValueError, match="scale"):
        CandidateFrame(scale=0.0)
