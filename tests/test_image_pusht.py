"""Image PushT: the flat observation layout, the CNN encoder, the image MLP and the other
architectures on images, streaming the zarr images as uint8, the ``pusht-image`` task and TAS on
an image base."""

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from rich.console import Console
from stable_baselines3.common.vec_env import DummyVecEnv

import tas_sb3  # noqa: F401  (registers the envs)
from tas_sb3.chunking import (
    ARCHITECTURES,
    DiffusionConfig,
    MinMaxNormalizer,
    MLPConfig,
    MLPPolicy,
    load_chunking_policy,
)
from tas_sb3.chunking.bc import BCConfig, BCWindows, train_bc
from tas_sb3.chunking.policy import fit_obs_normalizer
from tas_sb3.chunking.vision import ImageEncoder, crop_images
from tas_sb3.cli import main
from tas_sb3.data import PUSHT_IMAGE_LAYOUT, ImageObsStore, ReplayBuffer, load_pusht_image_demos
from tas_sb3.envs.pusht_render import PushTRenderer
from tas_sb3.tas import TASVecEnvWrapper
from tas_sb3.tas.policies import CandidateFrame, SelectorInputs
from tas_sb3.tas.train import TASTrainConfig, selector_policy_kwargs
from tas_sb3.tasks import PUSHT_ZARR_ENV

ZARR = Path(__file__).resolve().parents[1].parent / "shared/data/pusht/pusht_cchi_v7_replay.zarr"
needs_zarr = pytest.mark.skipif(not ZARR.exists(), reason=f"{ZARR} not present")
OBS_DIM = PUSHT_IMAGE_LAYOUT.size
# A CPU-cheap encoder for tests; the defaults are what a real run uses.
TINY = {"obs_shape": (OBS_DIM,), "image_shape": (96, 96, 3), "horizon": 4,
        "hidden_dims": (64, 64), "dropout": 0.0, "encoder_channels": (8, 16, 16, 16),
        "image_features": 16, "crop_size": 88}


def rendered_frames(n: int, seed: int = 0) -> tuple[ImageObsStore, np.ndarray]:
    """``n`` PushT frames of random scenes drawn by the env's renderer, and each block's x, y
    (which only the image shows: the agent is placed independently)."""
    rng = np.random.default_rng(seed)
    renderer = PushTRenderer(96)
    agents = rng.uniform(50, 450, size=(n, 2))
    blocks = np.column_stack([rng.uniform(150, 350, size=(n, 2)), rng.uniform(-np.pi, np.pi, n)])
    images = np.stack([renderer.render(tuple(a), tuple(b))
                       for a, b in zip(agents, blocks, strict=True)])
    return ImageObsStore(images, agents), blocks[:, :2].astype(np.float32)


def tiny_policy(seed: int = 0, **overrides) -> MLPPolicy:
    torch.manual_seed(seed)
    config = MLPConfig(**{**TINY, **overrides})
    store, _ = rendered_frames(8)
    return MLPPolicy(config, fit_obs_normalizer(store, config.image_shape),
                     MinMaxNormalizer(np.zeros(2), np.full(2, 512.0)))


def write_replay(path: Path, img: np.ndarray, episode_ends: np.ndarray, rows: int) -> None:
    """A Diffusion-Policy-style zarr store with PushT's keys, images chunked ``rows`` rows."""
    import zarr

    n = len(img)
    root = zarr.open_group(str(path), mode="w", zarr_format=2)
    rng = np.random.default_rng(0)
    arrays = {"img": img, "state": rng.uniform(0, 512, (n, 5)),
              "keypoint": rng.uniform(0, 512, (n, 9, 2)), "action": rng.uniform(0, 512, (n, 2)),
              "n_contacts": np.zeros((n, 1))}
    for key, value in arrays.items():
        value = value.astype(np.float32)
        array = root.create_array(f"data/{key}", shape=value.shape, dtype=np.float32,
                                  chunks=(rows, *value.shape[1:]))
        array[:] = value
    ends = root.create_array("meta/episode_ends", shape=episode_ends.shape, dtype=np.int64)
    ends[:] = episode_ends


def test_flat_obs_is_the_image_then_the_agent():
    flat = gym.make("tas_sb3/PushT-v0", obs_type="pixels_agent_pos_flat")
    parts = gym.make("tas_sb3/PushT-v0", obs_type="pixels_agent_pos")
    assert isinstance(flat.observation_space, gym.spaces.Box)
    assert flat.observation_space.shape == (96 * 96 * 3 + 2,)
    obs, _ = flat.reset(seed=3)
    ref, _ = parts.reset(seed=3)
    assert obs.dtype == np.float32 and obs in flat.observation_space
    np.testing.assert_array_equal(obs, PUSHT_IMAGE_LAYOUT.join(ref["pixels"], ref["agent_pos"]))
    images, state = PUSHT_IMAGE_LAYOUT.split(torch.from_numpy(obs))
    np.testing.assert_array_equal(images.numpy(), ref["pixels"])
    np.testing.assert_array_equal(state.numpy(), ref["agent_pos"])
    store = ImageObsStore(ref["pixels"][None], ref["agent_pos"][None])
    np.testing.assert_array_equal(store.take(np.zeros((1, 2), dtype=int))[0, 1], obs)
    with pytest.raises(TypeError, match="uint8"):
        ImageObsStore(ref["pixels"][None].astype(np.float32), ref["agent_pos"][None])


def test_crops_random_in_training_centre_in_eval():
    images = torch.arange(2 * 6 * 6).float().reshape(2, 6, 6, 1).repeat(8, 1, 1, 1)
    centre = crop_images(images, 4, random=False)
    torch.testing.assert_close(centre, images[:, 1:5, 1:5])
    crops = crop_images(images, 4, random=True, generator=torch.Generator().manual_seed(0))
    offsets = set()
    for crop, image in zip(crops, images, strict=True):
        # Each crop is a 4 × 4 window of its own image: its corner tells the offset.
        top, left = divmod(int(crop[0, 0, 0] - image[0, 0, 0]), 6)
        torch.testing.assert_close(crop, image[top:top + 4, left:left + 4])
        offsets.add((top, left))
    assert len(offsets) > 1
    with pytest.raises(ValueError, match="exceeds"):
        crop_images(images, 7, random=False)

    encoder = ImageEncoder((96, 96, 3), (8, 16, 16, 16), out_dim=12, crop_size=84)
    frames = torch.rand(3, 96, 96, 3) * 2 - 1
    assert encoder(frames).shape == (3, 12)
    encoder.eval()
    torch.testing.assert_close(encoder(frames), encoder(frames))
    encoder.train()
    assert not torch.allclose(encoder(frames), encoder(frames))


def test_image_mlp_protocol_encode_and_checkpoint(tmp_path):
    policy = tiny_policy(obs_horizon=2).eval()
    store, _ = rendered_frames(6, seed=1)
    obs = store.take(np.arange(6).reshape(3, 2))
    chunk = policy.predict_chunk(obs)
    assert chunk.shape == (3, 4, 2) and chunk.dtype == np.float32
    features = policy.encode(obs)
    assert features.shape == (3, 2 * (16 + 2))
    # The normalizer maps pixels from [0, 255] and fits only the agent's bounds.
    np.testing.assert_array_equal(policy.obs_normalizer.high[:5], 255.0)
    fitted_to = rendered_frames(8)[0].state                 # what tiny_policy fits
    np.testing.assert_array_equal(policy.obs_normalizer.low[-2:], fitted_to.min(0))
    loaded = load_chunking_policy(policy.save(tmp_path / "img"))
    assert loaded.config == policy.config and loaded.config.image_shape == (96, 96, 3)
    np.testing.assert_array_equal(loaded.predict_chunk(obs), chunk)
    np.testing.assert_array_equal(loaded.encode(obs), features)
    lowdim = MLPPolicy(MLPConfig(obs_shape=(20,)), MinMaxNormalizer.fit(np.eye(20)),
                       MinMaxNormalizer.fit(np.eye(2)))
    assert not hasattr(lowdim, "encode") and not hasattr(lowdim, "predict_chunk_and_encode")


def count_cnn_calls(policy) -> list[int]:
    calls = [0]
    policy.image_encoder.register_forward_hook(lambda *_: calls.__setitem__(0, calls[0] + 1))
    return calls


def test_predict_chunk_and_encode_runs_the_cnn_once():
    policy = tiny_policy(obs_horizon=2).eval()
    obs = rendered_frames(6, seed=2)[0].take(np.arange(6).reshape(3, 2))
    calls = count_cnn_calls(policy)
    chunk, features = policy.predict_chunk_and_encode(obs)
    assert calls[0] == 1
    np.testing.assert_array_equal(chunk, policy.predict_chunk(obs))
    np.testing.assert_array_equal(features, policy.encode(obs))
    assert calls[0] == 3


def test_predict_chunks_encodes_each_history_once():
    policy = tiny_policy(obs_horizon=2).eval()
    obs = rendered_frames(6, seed=2)[0].take(np.arange(6).reshape(3, 2))
    frames: list[int] = []
    policy.image_encoder.register_forward_hook(lambda _, inputs, __: frames.append(len(inputs[0])))
    chunks = policy.predict_chunks(obs, 5)
    assert frames == [6]  # 3 histories of 2 frames, not 15 of 2
    expected = policy.predict_chunk(np.repeat(obs, 5, axis=0))
    assert frames == [6, 30]
    np.testing.assert_allclose(chunks.reshape(expected.shape), expected, rtol=0, atol=1e-3)


def test_image_config_is_validated():
    with pytest.raises(ValueError, match="crop_size"):
        MLPConfig(**{**TINY, "crop_size": 97})
    with pytest.raises(ValueError, match="relative_to_obs"):
        MLPConfig(**TINY, relative_to_obs=(0, 1))
    with pytest.raises(ValueError, match="image_shape"):
        MLPConfig(**{**TINY, "obs_shape": (100,)})
    config = MLPConfig(**TINY, relative_to_obs=(OBS_DIM - 2, OBS_DIM - 1))
    assert config.image_layout.state_dim == 2
    with pytest.raises(ValueError, match=r"DiffusionConfig\.crop_size"):
        DiffusionConfig(obs_shape=(OBS_DIM,), image_shape=(96, 96, 3), crop_size=100)


def test_image_mlp_overfits_rendered_frames(tmp_path):
    store, targets = rendered_frames(32)
    policy = tiny_policy(obs_horizon=1)
    cfg = BCConfig(steps=250, batch_size=32, lr=2e-3, warmup_steps=20, ema_decay=None,
                   val_fraction=0.0, eval_every=250, checkpoint_every=250, early_step=250)
    # One frame per episode: its chunk repeats the block position, which only the image shows.
    trained = train_bc(policy, store, targets, np.arange(1, 33), cfg, tmp_path,
                       console=Console(quiet=True))
    chunks = trained.predict_chunk(store.take(np.arange(32)[:, None]))
    error = np.abs(chunks - targets[:, None, :]).mean() / 200.0   # of the 200 px block range
    assert error < 0.05, error        # predicting the mean block position: ~0.25


# The other architectures with the same tiny CNN: settings and steps that overfit 32 frames.
OTHER_ARCHS = {
    "cvae": ({"hidden_dims": (64, 64), "dropout": 0.0, "sample_prior": False}, 250),
    "vqbet": ({"hidden_dims": (64, 64), "vq_hidden_dims": (32,), "dropout": 0.0,
               "vq_steps": 100, "codebook_size": 8, "latent_dim": 16}, 500),
    "diffusion": ({"down_dims": (32, 64), "step_embed_dim": 32}, 600),
}


@pytest.mark.parametrize("arch", sorted(OTHER_ARCHS))
def test_every_architecture_reads_images(arch, tmp_path):
    """CVAE, VQ-BeT and diffusion read images through the same CNN as the MLP: each overfits
    frames whose target only the image shows, encodes, and round-trips its checkpoint."""
    settings, steps = OTHER_ARCHS[arch]
    encoder_fields = ("obs_shape", "image_shape", "horizon", "encoder_channels",
                      "image_features", "crop_size")
    policy_cls = ARCHITECTURES[arch]
    config = policy_cls.config_class(**{k: TINY[k] for k in encoder_fields}, obs_horizon=1,
                                     **settings)
    store, targets = rendered_frames(32)
    torch.manual_seed(0)
    policy = policy_cls(config, fit_obs_normalizer(store, config.image_shape),
                        MinMaxNormalizer(np.zeros(2), np.full(2, 512.0)))
    cnn_before = policy.image_encoder.out.weight.detach().clone()
    cfg = BCConfig(steps=steps, batch_size=32, lr=2e-3, warmup_steps=20, ema_decay=None,
                   val_fraction=0.0, eval_every=steps, checkpoint_every=steps, early_step=steps)
    trained = train_bc(policy, store, targets, np.arange(1, 33), cfg, tmp_path / "run",
                       console=Console(quiet=True))
    assert not torch.equal(trained.image_encoder.out.weight, cnn_before)   # trained end to end
    obs = store.take(np.arange(32)[:, None])
    torch.manual_seed(1)
    chunks = trained.predict_chunk(obs)
    error = np.abs(chunks - targets[:, None, :]).mean() / 200.0   # of the 200 px block range
    assert error < 0.1, error         # predicting the mean block position: ~0.25
    assert trained.encode(obs).shape == (32, 16 + 2)
    loaded = load_chunking_policy(trained.save(tmp_path / "saved"))
    torch.manual_seed(1)
    np.testing.assert_array_equal(loaded.predict_chunk(obs), chunks)


def test_frozen_encoder_from_another_checkpoint(tmp_path):
    """``encoder_from`` + ``freeze_encoder``: the CNN of a trained image policy is copied and
    kept fixed, BC reads its precomputed features instead of running it, and what it validated
    on is what the exported policy computes from the images."""
    store, targets = rendered_frames(32)
    quiet = Console(quiet=True)
    source_cfg = BCConfig(steps=250, batch_size=32, lr=2e-3, warmup_steps=20, ema_decay=None,
                          val_fraction=0.0, eval_every=250, checkpoint_every=250,
                          early_step=250)
    source = train_bc(tiny_policy(obs_horizon=1), store, targets, np.arange(1, 33), source_cfg,
                      tmp_path / "source", console=quiet)
    cfg = BCConfig(steps=300, batch_size=32, lr=2e-3, warmup_steps=20, ema_decay=None,
                   val_fraction=0.25, eval_every=300, checkpoint_every=300, early_step=300,
                   encoder_from=str(tmp_path / "source" / "policy"), freeze_encoder=True,
                   frozen_crops=3)
    head = tiny_policy(seed=1, obs_horizon=1, hidden_dims=(128, 128))
    trained = train_bc(head, store, targets, np.arange(1, 33), cfg, tmp_path / "frozen",
                       console=quiet)
    for name, weight in source.image_encoder.state_dict().items():
        torch.testing.assert_close(trained.image_encoder.state_dict()[name], weight,
                                   rtol=0, atol=0)
    train_eps = json_load(tmp_path / "frozen" / "run.json")["train_episodes"]
    obs = store.take(np.arange(32)[:, None])
    error = np.abs(trained.predict_chunk(obs[train_eps]) - targets[train_eps, None, :]).mean()
    assert error / 200.0 < 0.1, error / 200.0   # the mean block position: ~0.25
    # The logged validation MSE came from the cached centre-crop features; recompute it by
    # running the exported policy on the held-out images.
    val_eps = json_load(tmp_path / "frozen" / "run.json")["val_episodes"]
    logged = json_load_lines(tmp_path / "frozen" / "log.jsonl")[-1]["val_mse"]
    chunks = trained.predict_chunk(obs[val_eps])
    normalize = trained.action_normalizer.normalize
    recomputed = np.mean((normalize(chunks) - normalize(np.repeat(
        targets[val_eps, None, :], 4, axis=1))) ** 2)
    assert abs(recomputed - logged) < 1e-5 * max(1.0, logged), (recomputed, logged)

    with pytest.raises(ValueError, match="freeze_encoder needs encoder_from"):
        BCConfig(freeze_encoder=True)
    with pytest.raises(ValueError, match="init_from already copies"):
        BCConfig(init_from="a", encoder_from="b")
    other = tiny_policy(obs_horizon=1, image_features=8)
    with pytest.raises(ValueError, match=r"different CNN .*image_features"):
        train_bc(other, store, targets, np.arange(1, 33), cfg, tmp_path / "bad", console=quiet)
    bad = BCConfig(steps=1, encoder_from="pusht-keypoints-mlp")
    with pytest.raises(ValueError, match="reads no images"):
        train_bc(tiny_policy(obs_horizon=1), store, targets, np.arange(1, 33), bad,
                 tmp_path / "bad2", console=quiet)


def json_load(path: Path) -> dict:
    return json.loads(path.read_text())


def json_load_lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_image_mlp_checkpoints_saved_before_the_shared_encoder_load(tmp_path):
    """Image MLPs once named their CNN ``encoder``; such checkpoints still load."""
    from safetensors.torch import load_file, save_file

    policy = tiny_policy(obs_horizon=1).eval()
    path = policy.save(tmp_path / "new")
    weights = load_file(str(path / "model.safetensors"))
    old = {k.removeprefix("image_"): v for k, v in weights.items()}
    assert any(k.startswith("encoder.") for k in old)
    save_file(old, str(path / "model.safetensors"))
    obs = rendered_frames(2)[0].take(np.arange(2)[:, None])
    np.testing.assert_array_equal(load_chunking_policy(path).predict_chunk(obs),
                                  policy.predict_chunk(obs))


def test_streaming_loader_rounds_to_uint8(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 255, size=(12, 96, 96, 3)).astype(np.float32)
    img[0, 0, 0] = (-3.0, 254.7, 12.5)                  # clipped, rounded, round-half-even
    write_replay(tmp_path / "demo.zarr", img, np.array([5, 12]), rows=5)
    store, lowdim = load_pusht_image_demos(tmp_path / "demo.zarr")
    assert store.images.dtype == np.uint8 and store.images.shape == (12, 96, 96, 3)
    np.testing.assert_array_equal(store.images, np.clip(np.rint(img), 0, 255).astype(np.uint8))
    np.testing.assert_array_equal(store.state, lowdim["state"][:, :2])
    np.testing.assert_array_equal(ReplayBuffer(tmp_path / "demo.zarr").read_uint8("img"),
                                  store.images)
    windows = BCWindows(store, lowdim["action"], lowdim.episode_ends, obs_horizon=2, horizon=3)
    obs, _ = windows.get(torch.tensor([0, 6]))
    assert obs.dtype == torch.float32 and obs.shape == (2, 2, OBS_DIM)
    np.testing.assert_array_equal(obs[1, 0].numpy(), store.take(np.array(5)))  # clamped start


@needs_zarr
def test_env_renders_the_recorded_images():
    buf = ReplayBuffer(ZARR)
    rows = np.array([0, 4000, 25000])
    images = buf.read_rows("img", rows, dtype=np.uint8)
    states = buf.read_rows("state", rows)
    env = gym.make("tas_sb3/PushT-v0", obs_type="pixels_agent_pos_flat")
    for image, state in zip(images, states, strict=True):
        obs, _ = env.reset(options={"reset_to_state": state})
        np.testing.assert_array_equal(obs, PUSHT_IMAGE_LAYOUT.join(image, state[:2]))


@pytest.mark.parametrize(("name", "horizon"), [("pusht-image-diffusion", 32),
                                               ("pusht-image-vqbet-e2e", 8),
                                               ("pusht-image-mlp", 32),
                                               ("pusht-image-vqbet", 8)])
def test_shipped_image_bases_read_the_held_out_demonstrations(name, horizon):
    policy = load_chunking_policy(name)
    assert policy.metadata["task"] == "pusht-image"
    assert policy.is_stochastic == (policy.arch != "mlp")
    assert policy.metadata["eval"]["open-loop"]["n_episodes"] >= 500
    assert policy.horizon == horizon and policy.obs_horizon == 2
    if not ZARR.exists():
        pytest.skip(f"{ZARR} not present")
    # Four steps of each episode held out of its training, with the step before as history.
    buf = ReplayBuffer(ZARR)
    starts, ends = buf.episode_starts, np.asarray(buf.episode_ends)
    episodes = np.asarray(policy.metadata["val_episodes"])
    rows = (starts[episodes, None] + np.array([0.1, 0.3, 0.5, 0.7])
            * (ends - starts)[episodes, None]).astype(int).reshape(-1)
    history = np.stack([rows - 1, rows], 1)
    images = buf.read_rows("img", history.reshape(-1), dtype=np.uint8)
    agent = buf.read_rows("state", history.reshape(-1))[:, :2]
    obs = PUSHT_IMAGE_LAYOUT.join(images, agent).reshape(len(rows), 2, -1)
    actions = buf.read_rows("action", (rows[:, None] + np.arange(8)).reshape(-1))
    actions = actions.reshape(len(rows), 8, 2)

    def error(history: np.ndarray) -> float:
        torch.manual_seed(0)
        chunk = policy.predict_chunk(history)[:, :8]
        return float(np.linalg.norm(chunk - actions, axis=-1).mean())

    # Nearer the recorded actions than holding the agent where it is, and much nearer than
    # with the frames of other steps beside the same agent positions: it reads the image.
    hold = float(np.linalg.norm(agent.reshape(len(rows), 2, 2)[:, 1:] - actions, axis=-1).mean())
    swapped = obs.copy()
    swapped[..., :PUSHT_IMAGE_LAYOUT.image_size] = np.roll(
        obs[..., :PUSHT_IMAGE_LAYOUT.image_size], 7, axis=0)
    own = error(obs)
    assert own < hold and 1.5 * own < error(swapped)


def test_bc_command_trains_pusht_image(tmp_path, monkeypatch):
    monkeypatch.delenv(PUSHT_ZARR_ENV, raising=False)
    with pytest.raises(SystemExit, match=PUSHT_ZARR_ENV):
        main(["bc", "--env", "pusht-image", "--arch", "mlp", "--steps", "2"])
    store, _ = rendered_frames(10)
    write_replay(tmp_path / "demo.zarr", store.images.astype(np.float32), np.array([4, 10]),
                 rows=4)
    out = tmp_path / "run"
    rc = main(["bc", "--env", "pusht-image", "--arch", "mlp", "--steps", "2", "--out", str(out),
               "--data", str(tmp_path / "demo.zarr"), "--hyperparams", "hidden_dims:[32]",
               "encoder_channels:[8, 8]", "batch_size:4", "eval_every:2", "early_step:1",
               "val_fraction:0"])
    assert rc == 0
    policy = load_chunking_policy(out / "policy")
    assert policy.metadata["task"] == "pusht-image" and policy.config.image_shape == (96, 96, 3)


def test_tas_vec_wrapper_observes_image_features():
    policy = tiny_policy(obs_horizon=2).eval()
    venv = DummyVecEnv([lambda: gym.make("tas_sb3/PushT-v0", obs_type="pixels_agent_pos_flat")
                        for _ in range(2)])
    env = TASVecEnvWrapper(venv, policy, k=4)
    assert env.observation_space["obs"].shape == (2 * (16 + 2),)
    env.seed(0)
    obs = env.reset()
    assert obs["obs"].shape == (2, 36) and obs["candidates"].shape == (2, 4, 2)
    calls = count_cnn_calls(policy)
    obs, reward, _, info = env.step(np.array([0, 0]))
    assert calls[0] == 1                                  # chunks and features in one pass
    assert obs["obs"].shape == (2, 36) and np.all(np.isfinite(obs["obs"]))
    assert reward.shape == (2,) and info[0]["tas_index"] == 0
    # The selector sees exactly what encode() gives for the env's current history.
    history = env.engine._history
    np.testing.assert_array_equal(obs["obs"], policy.encode(history))


def test_image_preset_frames_candidates_as_offsets_from_the_agent():
    # The preset names the agent x, y after the flat frame; the selector must see each
    # candidate as (a − agent) / 25 px, the agent read from the env's physics.
    policy = tiny_policy(obs_horizon=2).eval()
    config = TASTrainConfig.for_env("tas_sb3/PushT-v0", "pixels_agent_pos_flat")
    assert config.base == "pusht-image-diffusion"
    venv = DummyVecEnv([lambda: gym.make("tas_sb3/PushT-v0", obs_type="pixels_agent_pos_flat")
                        for _ in range(2)])
    env = TASVecEnvWrapper(venv, policy, k=4)
    env.seed(3)
    env.reset()
    for _ in range(3):
        obs, *_ = env.step(np.array([0, 1]))
    frame = selector_policy_kwargs(config, policy)["candidate_frame"]
    inputs = SelectorInputs(env.observation_space, frame).inputs(
        {key: torch.as_tensor(value) for key, value in obs.items()})
    agent = np.array([e.unwrapped._agent.position for e in venv.envs])
    expected = (policy.action_normalizer.unnormalize(obs["candidates"]) - agent[:, None]) / 25
    valid = obs["mask"] > 0
    np.testing.assert_allclose(inputs.candidates[..., :2].numpy()[valid], expected[valid],
                               atol=1e-4)
    # A reference inside the image is not a position: the error names the state part.
    with pytest.raises(ValueError, match="state part"):
        CandidateFrame.for_base(policy, (0, 1), 25.0)
