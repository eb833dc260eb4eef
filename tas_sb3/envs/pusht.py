"""PushT on pymunk 7, faithful to Diffusion Policy's environment (Chi et al. 2023).

A kinematic disc (the agent) pushes a T-shaped block onto a fixed goal pose. The action is the
absolute target of the agent's PD controller; the reward is the covered fraction of the goal.
The human demonstrations of Diffusion Policy were recorded in the original environment; replayed
here open-loop from their first recorded state they are reproduced to ~1e-5 px (see
``docs/pusht.md``), which takes the original's physics quirks (centre of gravity, moment, damping
semantics) and its exact reset sequence.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pymunk
from gymnasium import spaces
from pymunk._chipmunk import lib as _chipmunk

from tas_sb3.data.image_obs import PUSHT_IMAGE_LAYOUT
from tas_sb3.envs.pusht_geometry import (
    BAR_BOX,
    BLOCK_CENTER_OF_GRAVITY,
    BLOCK_MASS,
    BLOCK_MOMENT,
    KEYPOINTS_BODY,
    STEM_BOX,
    SUCCESS_THRESHOLD,
    coverage,
)
from tas_sb3.envs.pusht_render import CANVAS, PushTRenderer

__all__ = ["OBS_TYPES", "PushTEnv", "replay_open_loop"]

OBS_TYPES = ("state", "keypoints", "pixels", "pixels_agent_pos", "pixels_agent_pos_flat")

_SIM_DT = 0.01  # physics at 100 Hz
_SUBSTEPS = 10  # control at 10 Hz
_KP, _KV = 100.0, 20.0
_AGENT_RADIUS = 15.0
_WALL_RADIUS = 2.0
_WALLS = (((5, 506), (5, 5)), ((5, 5), (506, 5)), ((506, 5), (506, 506)), ((5, 506), (506, 506)))
_TWO_PI = 2 * math.pi
_OBS_SIZE = 96


def _keypoint_matrix() -> np.ndarray:
    """M with ``M @ (cos, sin, bx, by, ax, ay)`` = the keypoints observation (one matmul)."""
    m = np.zeros((20, 6))
    u, v = KEYPOINTS_BODY[:, 0], KEYPOINTS_BODY[:, 1]
    m[0:18:2, 0], m[0:18:2, 1], m[0:18:2, 2] = u, -v, 1.0  # x = u cos - v sin + bx
    m[1:18:2, 0], m[1:18:2, 1], m[1:18:2, 3] = v, u, 1.0  # y = v cos + u sin + by
    m[18, 4] = m[19, 5] = 1.0
    return m


_KEYPOINT_MATRIX = _keypoint_matrix()


class PushTEnv(gym.Env):
    """Push a T-shaped block onto the goal pose (256, 256, π/4) with a kinematic disc.

    :param obs_type: ``"state"`` — Box(5): agent x, y, block x, y, angle (mod 2π, as in the
        original); ``"keypoints"`` — Box(20): the 9 block keypoints (x, y) flattened, then agent
        x, y; ``"pixels"`` — Box(96, 96, 3) uint8, the original's image; ``"pixels_agent_pos"`` —
        Dict(pixels, agent_pos); ``"pixels_agent_pos_flat"`` — the same two in one float32
        Box(27650): the image (HWC, 0–255) then agent x, y, as TAS needs one Box
        (:data:`tas_sb3.data.PUSHT_IMAGE_LAYOUT`).
    :param render_mode: ``None`` or ``"rgb_array"``: :meth:`render` returns the 512 × 512 canvas
        the original drew before shrinking it to the 96 × 96 observation.

    The action Box(0, 512, (2,)) is the absolute target of the agent's PD controller; it is not
    clipped (neither did the original). Each step runs 10 physics substeps of 0.01 s. The reward
    is ``clip(coverage / 0.95, 0, 1)``; the episode terminates when coverage exceeds 0.95, and
    the registered ``tas_sb3/PushT-v0`` truncates it after 300 steps. ``info`` holds
    ``coverage``, ``is_success``, ``n_contacts`` (contact points per substep, rounded up, as the
    original reported) and ``agent_pos``.

    ``reset(options={"reset_to_state": [ax, ay, bx, by, angle]})`` places the scene so that the
    ``state`` observation equals those numbers exactly (the angle taken modulo 2π, so for angles
    in [0, 2π) as recorded in the demonstrations).

    >>> import gymnasium as gym, tas_sb3                        # doctest: +SKIP
    >>> env = gym.make("tas_sb3/PushT-v0", obs_type="keypoints")  # doctest: +SKIP
    >>> obs, info = env.reset(seed=0)                          # doctest: +SKIP
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, obs_type: str = "state", render_mode: str | None = None) -> None:
        if obs_type not in OBS_TYPES:
            raise ValueError(f"obs_type must be one of {OBS_TYPES}, got {obs_type!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.obs_type = obs_type
        self.render_mode = render_mode
        self.action_space = spaces.Box(0.0, float(CANVAS), shape=(2,), dtype=np.float32)
        self.observation_space = _observation_space(obs_type)
        self._pixels = PushTRenderer(_OBS_SIZE) if obs_type.startswith("pixels") else None
        self._canvas: PushTRenderer | None = None
        self._space: pymunk.Space | None = None
        self._n_contacts = 0

    # -- gymnasium API -----------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        state = _reset_state(options)
        self._build_space()
        if state is None:
            rng = self.np_random
            agent = tuple(float(v) for v in rng.integers(50, 450, size=2, endpoint=True))
            block = tuple(float(v) for v in rng.integers(100, 400, size=2, endpoint=True))
            # Like the original: the integer position first, then the angle, which turns the
            # block about its centre of gravity (so the recorded position is not an integer).
            self._place(agent, block, float(rng.uniform(-math.pi, math.pi)), angle_first=False)
        else:
            # Angle first: setting it turns the body about its centre of gravity, so doing it
            # second would move the block. The position read back then rounds to the given
            # float32 numbers, and the priming step moves nothing (pymunk integrates positions
            # before it solves contacts): the state observation equals the request exactly.
            ax, ay, bx, by, angle = state
            self._place((ax, ay), (bx, by), angle, angle_first=True)
        self._n_contacts = self._contacts  # of the one priming substep
        return self._observation(), self._info(coverage(*self._block_pose()))

    def step(self, action):
        tx, ty = _check_action(action)
        space = self._space
        vx, vy, px, py = self._vx, self._vy, self._px, self._py
        self._contacts = 0
        # Plain float PD arithmetic, identical to the original's numpy/Vec2d mix in value but
        # ~10× cheaper. The kinematic agent moves exactly p += v·dt in pymunk, so its position
        # is tracked here instead of read back. The substeps call chipmunk directly: the same
        # C calls as Body.velocity and Space.step, without their Python bookkeeping (about a
        # quarter of a step's cost), which has nothing to do here: no body was added since the
        # last step, and the contact callback adds, removes and schedules nothing.
        if space._bodies_to_check or space._add_later or space._remove_later \
                or space._post_step_callbacks:  # never, unless someone edited the space
            space.step(0.0)
        body, cspace = self._agent._body, space._space
        set_velocity, step = _chipmunk.cpBodySetVelocity, _chipmunk.cpSpaceStep
        space._locked = True  # as Space.step: changes from callbacks would wait
        try:
            for _ in range(_SUBSTEPS):
                vx += (_KP * (tx - px) + _KV * (0.0 - vx)) * _SIM_DT
                vy += (_KP * (ty - py) + _KV * (0.0 - vy)) * _SIM_DT
                set_velocity(body, (vx, vy))
                step(cspace, _SIM_DT)
                px += vx * _SIM_DT
                py += vy * _SIM_DT
        finally:
            space._locked = False
        self._vx, self._vy, self._px, self._py = vx, vy, px, py
        self._n_contacts = -(-self._contacts // _SUBSTEPS)
        cov = coverage(*self._block_pose())
        reward = min(max(cov / SUCCESS_THRESHOLD, 0.0), 1.0)
        return self._observation(), reward, cov > SUCCESS_THRESHOLD, False, self._info(cov)

    def render(self) -> np.ndarray | None:
        """The 512 × 512 RGB canvas (``render_mode="rgb_array"``), else None."""
        if self.render_mode is None:
            return None
        if self._space is None:
            raise RuntimeError("call reset() before render()")
        if self._canvas is None:
            self._canvas = PushTRenderer(CANVAS)
        return self._canvas.render((self._px, self._py), self._block_pose())

    # -- internals ---------------------------------------------------------------------------

    def _build_space(self) -> None:
        """A fresh space per episode, as the original: contact caches and shape ids start anew."""
        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        # pymunk's damping scales velocities by damping**dt each step: 0 keeps no velocity from
        # one substep to the next, which the recorded data depends on (1.0 would be "none").
        space.damping = 0.0
        space.iterations = 10
        space.solver_mode = pymunk.SolverMode.BASELINE  # pin it: later pymunk may change it
        for a, b in _WALLS:
            space.add(pymunk.Segment(space.static_body, a, b, _WALL_RADIUS))
        # Bodies enter the space where the original created them, (256, 400) and (256, 300): the
        # spatial index keeps those first bounding boxes, and the recorded episodes that start
        # with the agent inside the T only replay with them.
        agent = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        agent.position = (256.0, 400.0)
        agent_shape = pymunk.Circle(agent, _AGENT_RADIUS)
        space.add(agent, agent_shape)
        block = pymunk.Body(BLOCK_MASS, BLOCK_MOMENT)
        bar = pymunk.Poly(block, _box_vertices(BAR_BOX))
        stem = pymunk.Poly(block, _box_vertices(STEM_BOX))
        block.center_of_gravity = BLOCK_CENTER_OF_GRAVITY
        block.position = (256.0, 300.0)
        space.add(block, bar, stem)  # friction and elasticity stay 0, as in the original
        space.on_collision(post_solve=self._count_contacts)
        self._space, self._agent, self._block = space, agent, block
        self._reindex_order = (bar, stem, agent_shape)

    def _place(self, agent: tuple[float, float], block: tuple[float, float], angle: float,
               angle_first: bool) -> None:
        self._agent.position = agent
        if angle_first:
            self._block.angle = angle
            self._block.position = block
        else:
            self._block.position = block
            self._block.angle = angle
        # The original re-indexed the shapes after placing the bodies (bar, stem, agent) and ran
        # one physics step, which primes the contact solver. Both matter when an episode starts
        # in contact (up to 16 px and 3.6 px off after one step otherwise).
        for shape in self._reindex_order:
            self._space.reindex_shape(shape)
        self._contacts = 0
        self._space.step(_SIM_DT)
        self._vx = self._vy = 0.0
        self._px, self._py = agent

    def _count_contacts(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        # len(arbiter.contact_point_set.points), without building the point set: a block
        # resting on a wall calls this every substep, and the set costs more than the physics.
        self._contacts += _chipmunk.cpArbiterGetCount(arbiter._arbiter)

    def _block_pose(self) -> tuple[float, float, float]:
        x, y = self._block.position
        return x, y, self._block.angle

    def _observation(self):
        bx, by, angle = self._block_pose()
        if self.obs_type == "state":
            return np.array((self._px, self._py, bx, by, angle % _TWO_PI), dtype=np.float32)
        if self.obs_type == "keypoints":
            pose = (math.cos(angle), math.sin(angle), bx, by, self._px, self._py)
            return (_KEYPOINT_MATRIX @ pose).astype(np.float32)
        pixels = self._pixels.render((self._px, self._py), (bx, by, angle))
        if self.obs_type == "pixels":
            return pixels
        if self.obs_type == "pixels_agent_pos_flat":
            return PUSHT_IMAGE_LAYOUT.join(pixels, np.array((self._px, self._py)))
        return {"pixels": pixels, "agent_pos": np.array((self._px, self._py), dtype=np.float32)}

    def _info(self, cov: float) -> dict[str, Any]:
        return {
            "coverage": cov,
            "is_success": cov > SUCCESS_THRESHOLD,
            "n_contacts": self._n_contacts,
            "agent_pos": np.array((self._px, self._py)),
        }


def replay_open_loop(env: gym.Env, first_state, actions) -> tuple[np.ndarray, np.ndarray]:
    """Replay ``actions (T, 2)`` open-loop from ``first_state`` (a recorded ``state`` row).

    :param env: a :class:`PushTEnv`, wrapped or not; it is reset.
    :return: the state after the reset and after every action, ``(T + 1, 5)`` float64 (block
        angle not wrapped), and the coverage at each of those, ``(T + 1,)``.
    """
    env = env.unwrapped
    if not isinstance(env, PushTEnv):
        raise TypeError(f"replay_open_loop needs a PushTEnv, got {type(env).__name__}")
    env.reset(options={"reset_to_state": first_state})
    states = np.empty((len(actions) + 1, 5))
    covers = np.empty(len(actions) + 1)
    for t in range(len(actions) + 1):
        if t:
            env.step(actions[t - 1])
        bx, by, angle = env._block_pose()
        states[t] = (env._px, env._py, bx, by, angle)
        covers[t] = coverage(bx, by, angle)
    return states, covers


def _box_vertices(box: tuple[float, float, float, float]) -> list[tuple[float, float]]:
    xmin, xmax, ymin, ymax = box
    return [(xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax)]


def _observation_space(obs_type: str) -> spaces.Space:
    # Positions are unbounded: the kinematic agent ignores the walls, and a fast push can tunnel
    # the block through the thin (radius 2) walls as in the original, putting keypoints at
    # -40 or 550 px. A [0, 512] box would be violated by real observations.
    pixels = spaces.Box(0, 255, shape=(_OBS_SIZE, _OBS_SIZE, 3), dtype=np.uint8)
    agent_pos = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
    if obs_type == "state":
        low = np.array([-np.inf] * 4 + [0.0], dtype=np.float32)
        high = np.array([np.inf] * 4 + [_TWO_PI], dtype=np.float32)
        return spaces.Box(low, high, dtype=np.float32)
    if obs_type == "keypoints":
        return spaces.Box(-np.inf, np.inf, shape=(20,), dtype=np.float32)
    if obs_type == "pixels":
        return pixels
    if obs_type == "pixels_agent_pos_flat":
        return PUSHT_IMAGE_LAYOUT.space()
    return spaces.Dict({"pixels": pixels, "agent_pos": agent_pos})


def _check_action(action) -> tuple[float, float]:
    """The action as two Python floats; ValueError for a wrong shape or a non-finite value."""
    a = np.asarray(action)
    if a.shape != (2,):
        raise ValueError(f"PushT action must have shape (2,) (target x, y in px), got shape "
                         f"{a.shape}")
    try:
        tx, ty = float(a[0]), float(a[1])
    except (TypeError, ValueError) as exc:
        raise ValueError(f"PushT action must be numeric, got {action!r}") from exc
    if not (math.isfinite(tx) and math.isfinite(ty)):
        raise ValueError(f"PushT action must be finite, got {action!r} (NaN or inf)")
    return tx, ty


def _reset_state(options: dict[str, Any] | None) -> tuple[float, ...] | None:
    """The validated ``reset_to_state`` option as 5 floats, or None for a random reset."""
    if not options:
        return None
    unknown = set(options) - {"reset_to_state"}
    if unknown:
        raise ValueError(f"unknown reset options {sorted(unknown)}; PushT accepts "
                         "'reset_to_state'")
    raw = options["reset_to_state"]
    if raw is None:
        return None
    try:
        state = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"reset_to_state must be 5 numbers [agent_x, agent_y, block_x, "
                         f"block_y, block_angle], got {raw!r}") from exc
    if state.shape != (5,):
        raise ValueError(f"reset_to_state must be 5 numbers [agent_x, agent_y, block_x, "
                         f"block_y, block_angle], got shape {state.shape}")
    if not np.all(np.isfinite(state)):
        raise ValueError(f"reset_to_state must be finite, got {state.tolist()}")
    return tuple(state.tolist())
