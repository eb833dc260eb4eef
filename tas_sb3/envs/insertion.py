"""Peg insertion in MuJoCo: grasp a square peg, carry it, insert it into a tight square socket
(the FurnitureBench one_leg analogue; leg 3 × 3 × 8.75 cm, 1 mm clearance per side; peg and
socket placed within ±1.5 cm of their nominal positions, FurnitureBench's "low" randomization).

A parallel gripper is driven at 10 Hz by Cartesian end-effector position targets plus a
gripper command: action ``[x, y, z, grip]`` (metres; grip −1 open … 1 closed). The target moves
the hand's mocap at most ``max_step`` per control step; a weld constraint drags the hand, and
position-controlled fingers squeeze with a limited force. Observation (17): peg position (3)
and quaternion (4, w x y z), socket position (3), end-effector position (3) and linear
velocity (3), gripper opening (1). Reward: 1 when the peg sits at least ``insert_depth`` deep in
the socket (the episode then ends); ``info["is_success"]``, ``info["grasped"]``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

__all__ = ["PegInsertionEnv", "ScriptedInserter"]

PEG_HALF = np.array([0.015, 0.015, 0.04375])
CLEARANCE = 0.001
WALL_HEIGHT = 0.03
WALL_THICK = 0.01
PEG_HOME = np.array([-0.1, 0.0])
SOCKET_HOME = np.array([0.12, 0.0])
RANDOMIZATION = 0.015

_XML = """
<mujoco model="peg_insertion">
  <option timestep="{dt}" gravity="0 0 -9.81" cone="elliptic" impratio="10"/>
  <default>
    <geom friction="1.0 0.02 0.002" solref="0.004 1" solimp="0.95 0.99 0.001"/>
  </default>
  <worldbody>
    <geom name="table" type="plane" size="0.6 0.6 0.01" pos="0 0 0"/>
    <body name="socket" pos="0.15 0 0">
{walls}
    </body>
    <body name="peg" pos="-0.1 0 {peg_z}">
      <freejoint name="peg"/>
      <geom name="peg" type="box" size="{px} {py} {pz}" mass="0.05" condim="6"
            friction="1.2 0.05 0.005" rgba="0.8 0.6 0.3 1"/>
    </body>
    <body name="target" mocap="true" pos="0 0 0.2"/>
    <body name="hand" pos="0 0 0.2">
      <freejoint name="hand"/>
      <geom name="palm" type="box" size="0.02 0.05 0.01" mass="0.3" rgba="0.3 0.3 0.3 1"/>
      <body name="finger_l" pos="0 0.03 -0.03">
        <joint name="finger_l" type="slide" axis="0 -1 0" range="0 0.03" damping="5"/>
        <geom name="finger_l" type="box" size="0.01 0.004 0.02" mass="0.02" condim="6"
              friction="1.5 0.05 0.005" rgba="0.2 0.2 0.7 1"/>
      </body>
      <body name="finger_r" pos="0 -0.03 -0.03">
        <joint name="finger_r" type="slide" axis="0 1 0" range="0 0.03" damping="5"/>
        <geom name="finger_r" type="box" size="0.01 0.004 0.02" mass="0.02" condim="6"
              friction="1.5 0.05 0.005" rgba="0.2 0.2 0.7 1"/>
      </body>
    </body>
  </worldbody>
  <equality>
    <weld body1="target" body2="hand" solref="0.02 1"/>
  </equality>
  <actuator>
    <position name="finger_l" joint="finger_l" kp="300" ctrlrange="0 0.03" forcerange="-15 15"/>
    <position name="finger_r" joint="finger_r" kp="300" ctrlrange="0 0.03" forcerange="-15 15"/>
  </actuator>
</mujoco>
"""


def _walls() -> str:
    inner = PEG_HALF[0] + CLEARANCE            # half side of the hole
    h, t = WALL_HEIGHT / 2, WALL_THICK / 2
    off = inner + t
    span = inner + WALL_THICK
    walls = [(off, 0, t, span), (-off, 0, t, span), (0, off, span, t), (0, -off, span, t)]
    return "\n".join(f'      <geom name="wall{i}" type="box" pos="{x} {y} {h}" '
                     f'size="{sx} {sy} {h}" rgba="0.5 0.5 0.5 1"/>'
                     for i, (x, y, sx, sy) in enumerate(walls))


class PegInsertionEnv(gym.Env[np.ndarray, np.ndarray]):
    """See the module docstring.

    :param max_step: largest move of the end-effector target per control step (m)
    :param insert_depth: how deep the peg's bottom must sit below the socket's rim (m)
    :param substeps: physics steps per 0.1 s control step (10 Hz)
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, max_step: float = 0.02, insert_depth: float = 0.02,
                 substeps: int = 25) -> None:
        xml = _XML.format(walls=_walls(), peg_z=PEG_HALF[2], px=PEG_HALF[0], py=PEG_HALF[1],
                          pz=PEG_HALF[2], dt=0.1 / substeps)
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self.max_step, self.insert_depth, self.substeps = max_step, insert_depth, substeps
        low = np.array([-0.3, -0.3, 0.0, -1.0], dtype=np.float32)
        high = np.array([0.3, 0.3, 0.3, 1.0], dtype=np.float32)
        self.action_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (17,), np.float64)
        m = self.model
        self._peg = m.body("peg").id
        self._hand = m.body("hand").id
        self._socket = m.body("socket").id
        self._peg_qpos = m.joint("peg").qposadr[0]
        self._hand_qpos = m.joint("hand").qposadr[0]
        self._fingers = [m.joint("finger_l").qposadr[0], m.joint("finger_r").qposadr[0]]
        self._finger_geoms = {m.geom("finger_l").id, m.geom("finger_r").id}
        self._peg_geom = m.geom("peg").id

    # --- state ------------------------------------------------------------------------------

    @property
    def peg_pos(self) -> np.ndarray:
        return self.data.xpos[self._peg].copy()

    @property
    def socket_pos(self) -> np.ndarray:
        return self.model.body_pos[self._socket].copy()

    @property
    def ee_pos(self) -> np.ndarray:
        return self.data.xpos[self._hand].copy()

    def inserted_depth(self) -> float:
        """How far the peg's bottom is below the socket rim (negative: above it), counted only
        while the peg's centre is within the clearance of the hole's axis (-inf otherwise)."""
        offset = self.peg_pos[:2] - self.socket_pos[:2]
        # Inside, the walls allow at most the clearance (plus contact penetration, < 0.2 mm).
        if np.max(np.abs(offset)) > CLEARANCE + 2e-4:
            return -np.inf
        bottom = self.peg_pos[2] - PEG_HALF[2]
        return WALL_HEIGHT - bottom

    def grasped(self) -> bool:
        """Both fingers touch the peg."""
        touching = set()
        for c in self.data.contact[:self.data.ncon]:
            pair = {c.geom1, c.geom2}
            if self._peg_geom in pair:
                touching |= pair & self._finger_geoms
        return touching == self._finger_geoms

    def _obs(self) -> np.ndarray:
        quat = self.data.xquat[self._peg]
        vel = self.data.qvel[self.model.joint("hand").dofadr[0]:][:3]
        width = 0.06 - sum(self.data.qpos[i] for i in self._fingers)
        return np.concatenate([self.peg_pos, quat, self.socket_pos, self.ee_pos, vel,
                               [width]])

    # --- gym API ----------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        rng = self.np_random
        mujoco.mj_resetData(self.model, self.data)
        # FurnitureBench's "low" randomization: parts within ±1.5 cm of their nominal places.
        peg_xy = PEG_HOME + rng.uniform(-RANDOMIZATION, RANDOMIZATION, 2)
        socket_xy = SOCKET_HOME + rng.uniform(-RANDOMIZATION, RANDOMIZATION, 2)
        self.model.body_pos[self._socket, :2] = socket_xy
        q = self.data.qpos
        q[self._peg_qpos:self._peg_qpos + 3] = [*peg_xy, PEG_HALF[2]]
        q[self._peg_qpos + 3:self._peg_qpos + 7] = [1, 0, 0, 0]
        hand = np.array([*rng.uniform(-0.02, 0.02, 2), 0.2])
        q[self._hand_qpos:self._hand_qpos + 3] = hand
        q[self._hand_qpos + 3:self._hand_qpos + 7] = [1, 0, 0, 0]
        self.data.mocap_pos[0] = hand
        self.data.ctrl[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self._succeeded = False
        return self._obs(), self._info()

    def _info(self) -> dict[str, Any]:
        depth = self.inserted_depth()
        return {"is_success": bool(depth >= self.insert_depth), "grasped": self.grasped(),
                "inserted_depth": float(depth) if np.isfinite(depth) else -1.0,
                "agent_pos": self.ee_pos}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.clip(np.asarray(action, dtype=np.float64), self.action_space.low,
                    self.action_space.high)
        start = self.data.mocap_pos[0].copy()
        goal = start + np.clip(a[:3] - start, -self.max_step, self.max_step)
        # grip -1 -> fingers open (joint 0), 1 -> closed (joint 0.03: they meet in the middle)
        self.data.ctrl[:] = 0.015 * (a[3] + 1.0)
        for i in range(self.substeps):
            self.data.mocap_pos[0] = start + (goal - start) * (i + 1) / self.substeps
            mujoco.mj_step(self.model, self.data)
        info = self._info()
        reward = float(info["is_success"] and not self._succeeded)
        self._succeeded |= info["is_success"]
        return self._obs(), reward, info["is_success"], False, info


class ScriptedInserter:
    """A scripted demonstrator with human-like variety: approach height and side, speed,
    pauses and small corrections differ per episode (seeded).

    ``act(obs)`` returns the next action; call ``reset(seed)`` at each episode start.
    """

    def __init__(self, aim_offset: tuple[float, float] = (0.0, 0.0)) -> None:
        """:param aim_offset: a constant xy error of where it aims the peg (m), for tests"""
        self.rng = np.random.default_rng()
        self.aim_offset = np.asarray(aim_offset, dtype=np.float64)
        self.phase = 0
        self.wait = 0

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self.phase, self.wait = 0, 0
        self.speed = self.rng.uniform(0.6, 1.0)
        self.hover = self.rng.uniform(0.04, 0.08)
        self.carry = self.rng.uniform(0.12, 0.18)
        self.side = self.rng.choice([-1.0, 1.0]) * self.rng.uniform(0.0, 0.06)
        self.grasp_offset = self.rng.uniform(0.0, 0.01)    # where along the peg it grasps

    def act(self, obs: np.ndarray) -> np.ndarray:
        peg, socket, ee = obs[0:3], obs[7:10], obs[10:13]
        # Palm above the peg by 12-22 mm: the fingers hold 2-3 cm of its upper part.
        grasp_z = peg[2] + PEG_HALF[2] + 0.012 + self.grasp_offset
        step = 0.02 * self.speed
        if self.wait > 0:
            self.wait -= 1
            return self._last
        grip = -1.0
        if self.phase == 0:                       # above the peg
            target = np.array([peg[0], peg[1], grasp_z + self.hover])
            if np.linalg.norm(target - ee) < 0.004:
                self.phase, self.wait = 1, int(self.rng.integers(0, 3))
        elif self.phase == 1:                     # down around it
            target = np.array([peg[0], peg[1], grasp_z])
            if abs(ee[2] - grasp_z) < 0.003:
                self.phase, self.wait = 2, 0
        elif self.phase == 2:                     # close
            target, grip = np.array([peg[0], peg[1], grasp_z]), 1.0
            self.phase, self.wait = 3, int(self.rng.integers(5, 8))
            self.lift = np.array([ee[0], ee[1] + self.side, ee[2] + self.carry])
        elif self.phase == 3:                     # lift, via a side waypoint
            grip = 1.0
            target = self.lift
            if np.linalg.norm(ee - self.lift) < 0.005:
                self.phase = 4
        elif self.phase == 4:                     # over the socket (peg centred on it)
            grip = 1.0
            aim = socket[:2] + self.aim_offset
            offset = peg[:2] - ee[:2]
            target = np.array([aim[0] - offset[0], aim[1] - offset[1], ee[2]])
            # Hand-steadiness: small corrections on the way.
            target[:2] += self.rng.normal(0.0, 0.0005, 2)
            if np.linalg.norm(peg[:2] - aim) < 0.002:
                self.phase, self.wait = 5, int(self.rng.integers(0, 4))
        else:                                     # slow descent with corrections
            grip = 1.0
            aim = socket[:2] + self.aim_offset
            offset = peg[:2] - ee[:2]
            target = np.array([aim[0] - offset[0], aim[1] - offset[1], ee[2] - 0.008])
            step = 0.008
        delta = np.clip(target - ee, -step, step)
        self._last = np.array([*(ee + delta), grip], dtype=np.float32)
        return self._last


def paper_noise_groups() -> dict[str, Any]:
    """The paper's Table I noise on this task's observation layout."""
    from tas_sb3.envs.noise import PAPER_NOISE, NoiseGroup

    def group(indices: range, quantity: str, kind: str = "additive") -> NoiseGroup:
        return NoiseGroup(indices, *PAPER_NOISE[quantity], kind=kind)

    return {"peg_position": group(range(0, 3), "part_position"),
            "peg_rotation": group(range(3, 7), "part_rotation", "quaternion"),
            "socket_position": group(range(7, 10), "part_position"),
            "ee_position": group(range(10, 13), "ee_position"),
            "ee_linear_velocity": group(range(13, 16), "ee_linear_velocity")}


def make_noisy_peg_insertion(**kwargs: Any) -> gym.Env:
    """``PegInsertionEnv`` seen through the paper's noise model (the noisy variant)."""
    from tas_sb3.envs.noise import ObservationNoise

    return ObservationNoise(PegInsertionEnv(**kwargs), paper_noise_groups())


def collect_demos(n_episodes: int, seed: int = 0, noisy: bool = False,
                  max_steps: int = 200) -> dict[str, np.ndarray]:
    """Scripted demonstrations: ``obs``, ``action`` (both per step) and ``episode_ends``
    (cumulative lengths, as the PushT data), successful episodes only (seeds ``seed``, ...;
    a failed attempt is skipped and reported in ``attempts``)."""
    env = make_noisy_peg_insertion() if noisy else PegInsertionEnv()
    demo = ScriptedInserter()
    obs_all, act_all, ends = [], [], []
    attempts = 0
    while len(ends) < n_episodes:
        episode_seed = seed + attempts
        attempts += 1
        obs, _ = env.reset(seed=episode_seed)
        demo.reset(episode_seed)
        ep_obs, ep_act = [], []
        for _ in range(max_steps):
            action = demo.act(obs)
            ep_obs.append(obs)
            ep_act.append(action)
            obs, _, terminated, _, info = env.step(action)
            if terminated:
                break
        if info["is_success"]:
            obs_all += ep_obs
            act_all += ep_act
            ends.append(len(obs_all))
    return {"obs": np.asarray(obs_all, dtype=np.float32),
            "action": np.asarray(act_all, dtype=np.float32),
            "episode_ends": np.asarray(ends, dtype=np.int64),
            "attempts": np.asarray(attempts)}
