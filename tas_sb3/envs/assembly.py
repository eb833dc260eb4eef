"""MuJoCo assembly tasks in the spirit of FurnitureBench: grasp parts, carry them and fit them
into tight square holes, one subtask after the other.

One mechanism (:class:`AssemblyEnv`, built from an :class:`AssemblySpec`) makes three tasks:

- ``PEG_INSERTION`` — a 3 × 3 × 8.75 cm peg (FurnitureBench's leg) into a socket (one_leg);
- ``PEG_AND_CAP`` — the peg into the socket, then a square cap slid down over the peg's top
  (lamp: bulb into the base, then the hood over it);
- ``TWO_PEGS`` — two pegs into two sockets, in order (round_table: two assembled pairs).

Every hole has **1 mm clearance per side** and a 4 mm × 45° chamfer at its mouth, so a peg aimed
within ~5 mm is guided in and one aimed further off is not. Parts and sockets are placed within
±1.5 cm of their nominal positions (FurnitureBench's "low" randomization).

A parallel gripper is driven at 10 Hz by Cartesian end-effector position targets plus a gripper
command: action ``[x, y, z, grip]`` (metres; grip −1 open … 1 closed). The target moves the
hand's mocap at most ``max_step`` per control step; a weld constraint drags the hand, and
position-controlled fingers squeeze with a limited force.

Observation: per part its position (3) and quaternion (4, w x y z), per socket its position
(3), then end-effector position (3) and linear velocity (3) and the gripper opening (1).
Reward: 1 on the step a subtask is first completed (subtasks count in order); the episode ends
when all are. ``info``: ``is_success`` (all done), ``subtasks_done``, ``n_subtasks``,
``grasped`` (both fingers touch a part), ``agent_pos`` (end effector).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

__all__ = ["PEG_AND_CAP", "PEG_INSERTION", "SPECS", "TWO_PEGS", "AssemblyEnv", "AssemblySpec",
           "Part", "ScriptedAssembler", "Socket", "Stage", "collect_demos", "get_spec",
           "make_noisy", "noise_groups"]

CLEARANCE = 0.001
CHAMFER = 0.004
RANDOMIZATION = 0.015
PEG_HALF = (0.015, 0.015, 0.04375)
# The palm's half height and the fingers' reach below the hand's origin.
_PALM_HALF_Z = 0.01
_FINGER_REACH = 0.05
_OPEN_GAP = 0.072          # between the fingers' inner faces, open


@dataclass(frozen=True)
class Part:
    """A free part standing upright on the table: a box, or (``hole``) a square frame with a
    hole of that half side through it (chamfered at the bottom)."""

    name: str
    half: tuple[float, float, float]
    home: tuple[float, float]
    hole: float | None = None
    mass: float = 0.05


@dataclass(frozen=True)
class Socket:
    """A square hole fixed to the table (walls ``height`` tall), chamfered at the top."""

    name: str
    home: tuple[float, float]
    inner: float = PEG_HALF[0] + CLEARANCE
    height: float = 0.03
    thick: float = 0.01


@dataclass(frozen=True)
class Stage:
    """Subtask: fit part ``part`` to ``target`` (a socket, or a part) with ``depth`` of axial
    overlap, laterally within the hole's clearance."""

    part: str
    target: str
    depth: float = 0.02


@dataclass(frozen=True)
class AssemblySpec:
    """What a task is made of; ``max_episode_steps`` is its registered time limit."""

    name: str
    parts: tuple[Part, ...]
    sockets: tuple[Socket, ...]
    stages: tuple[Stage, ...]
    max_episode_steps: int

    @property
    def obs_dim(self) -> int:
        return 7 * len(self.parts) + 3 * len(self.sockets) + 7


PEG_INSERTION = AssemblySpec(
    "peg-insertion", (Part("peg", PEG_HALF, (-0.1, 0.0)),), (Socket("socket", (0.12, 0.0)),),
    (Stage("peg", "socket"),), 200)
PEG_AND_CAP = AssemblySpec(
    "peg-and-cap",
    (Part("peg", PEG_HALF, (-0.1, 0.07)),
     Part("cap", (0.026, 0.026, 0.015), (-0.1, -0.08), hole=PEG_HALF[0] + CLEARANCE,
          mass=0.03)),
    (Socket("socket", (0.12, 0.0)),),
    (Stage("peg", "socket"), Stage("cap", "peg", depth=0.015)), 400)
TWO_PEGS = AssemblySpec(
    "two-pegs",
    (Part("peg_a", PEG_HALF, (-0.1, 0.06)), Part("peg_b", PEG_HALF, (-0.1, -0.06))),
    (Socket("socket_a", (0.12, 0.06)), Socket("socket_b", (0.12, -0.06))),
    (Stage("peg_a", "socket_a"), Stage("peg_b", "socket_b")), 400)
SPECS = {s.name: s for s in (PEG_INSERTION, PEG_AND_CAP, TWO_PEGS)}


def get_spec(task: AssemblySpec | str) -> AssemblySpec:
    """``task`` itself, or the spec of that name."""
    if isinstance(task, AssemblySpec):
        return task
    if task not in SPECS:
        raise ValueError(f"unknown assembly task {task!r}; available: {sorted(SPECS)}")
    return SPECS[task]


# --- geometry --------------------------------------------------------------------------------


def _box(name: str, pos: np.ndarray, half: np.ndarray, quat: np.ndarray | None = None,
         rgba: str = "0.5 0.5 0.5 1", extra: str = "") -> str:
    q = "" if quat is None else ' quat="{} {} {} {}"'.format(*np.round(quat, 8))
    return (f'<geom name="{name}" type="box" pos="{pos[0]:.6f} {pos[1]:.6f} {pos[2]:.6f}" '
            f'size="{half[0]:.6f} {half[1]:.6f} {half[2]:.6f}"{q} rgba="{rgba}" {extra}/>')


def hole_geoms(prefix: str, inner: float, thick: float, z0: float, height: float,
               opening: str, rgba: str, extra: str = "") -> list[str]:
    """Box geoms of a square hole (half side ``inner``) through walls ``thick`` thick, spanning
    ``z0 … z0 + height`` in the body frame, with a 45° chamfer of ``CHAMFER`` at its mouth
    (``opening`` ``"up"``: the top, ``"down"``: the bottom)."""
    c, up = CHAMFER, opening == "up"
    sz = 1.0 if up else -1.0
    mouth, far = (z0 + height, z0) if up else (z0, z0 + height)   # chamfered and plain ends
    inner_z = mouth - sz * c                          # where the chamfer meets the hole
    span = inner + thick
    geoms = []
    for i, d in enumerate((np.array([1.0, 0, 0]), np.array([-1.0, 0, 0]),
                           np.array([0, 1.0, 0]), np.array([0, -1.0, 0]))):
        t = np.cross([0, 0, 1.0], d)                  # along the wall
        along = np.abs(t)
        # Full-thickness wall outside the chamfer band, recessed wall inside it.
        for j, ((zlo, zhi), x0) in enumerate(((sorted((far, inner_z)), inner),
                                              (sorted((inner_z, mouth)), inner + c))):
            centre = d * (x0 + span) / 2 + np.array([0, 0, (zlo + zhi) / 2])
            half = np.abs(d) * (span - x0) / 2 + along * span + np.array([0, 0, (zhi - zlo) / 2])
            geoms.append(_box(f"{prefix}_wall{i}{j}", centre, half, rgba=rgba, extra=extra))
        # The chamfer plate, from (inner, inner_z) to (inner + c, mouth), sunk into the wall.
        s = (d + np.array([0, 0, sz])) / np.sqrt(2)
        material = (d - np.array([0, 0, sz])) / np.sqrt(2)
        plate = 0.0015
        centre = d * (inner + c / 2) + np.array([0, 0, (inner_z + mouth) / 2]) + plate * material
        rot = np.column_stack([s, t, np.cross(s, t)])
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, rot.flatten())
        geoms.append(_box(f"{prefix}_chamfer{i}", centre, np.array([c / np.sqrt(2), span, plate]),
                          quat, rgba=rgba, extra=extra))
    return geoms


def _part_xml(part: Part) -> str:
    hx, _, hz = part.half
    if part.hole is None:
        geoms = [_box(part.name, np.zeros(3), np.array(part.half), rgba="0.8 0.6 0.3 1",
                      extra=f'mass="{part.mass}" condim="6" friction="1.2 0.05 0.005"')]
    else:
        each = part.mass / 12
        geoms = hole_geoms(part.name, part.hole, hx - part.hole, -hz, 2 * hz, "down",
                           "0.3 0.6 0.8 1", f'mass="{each:.6f}" condim="6" '
                                            'friction="1.2 0.05 0.005"')
    body = "\n        ".join(geoms)
    return (f'<body name="{part.name}" pos="{part.home[0]} {part.home[1]} {hz}">\n'
            f'      <freejoint name="{part.name}"/>\n        {body}\n    </body>')


def _socket_xml(s: Socket) -> str:
    geoms = "\n      ".join(hole_geoms(s.name, s.inner, s.thick, 0.0, s.height, "up",
                                      "0.5 0.5 0.5 1"))
    return f'<body name="{s.name}" pos="{s.home[0]} {s.home[1]} 0">\n      {geoms}\n    </body>'


_XML = """
<mujoco model="{name}">
  <option timestep="{dt}" gravity="0 0 -9.81" cone="elliptic" impratio="10"/>
  <default>
    <geom friction="1.0 0.02 0.002" solref="0.004 1" solimp="0.95 0.99 0.001"/>
  </default>
  <worldbody>
    <light pos="0 -0.3 1.0" dir="0 0.3 -1" directional="true"/>
    <camera name="front" pos="0.02 -0.55 0.42" xyaxes="1 0 0 0 0.6 0.8"/>
    <geom name="table" type="plane" size="0.6 0.6 0.01" pos="0 0 0" rgba="0.85 0.85 0.8 1"/>
    {sockets}
    {parts}
    <body name="target" mocap="true" pos="0 0 0.2"/>
    <body name="hand" pos="0 0 0.2">
      <freejoint name="hand"/>
      <geom name="palm" type="box" size="0.02 0.05 {palm}" mass="0.3" rgba="0.3 0.3 0.3 1"/>
      <body name="finger_l" pos="0 0.04 -0.03">
        <joint name="finger_l" type="slide" axis="0 -1 0" range="0 0.04" damping="40"/>
        <geom name="finger_l" type="box" size="0.01 0.004 0.02" mass="0.1" condim="6"
              friction="1.5 0.05 0.005" rgba="0.2 0.2 0.7 1"/>
      </body>
      <body name="finger_r" pos="0 -0.04 -0.03">
        <joint name="finger_r" type="slide" axis="0 1 0" range="0 0.04" damping="40"/>
        <geom name="finger_r" type="box" size="0.01 0.004 0.02" mass="0.1" condim="6"
              friction="1.5 0.05 0.005" rgba="0.2 0.2 0.7 1"/>
      </body>
    </body>
  </worldbody>
  <equality>
    <weld body1="target" body2="hand" solref="0.02 1"/>
  </equality>
  <actuator>
    <position name="finger_l" joint="finger_l" kp="100" ctrlrange="0 0.04" forcerange="-15 15"/>
    <position name="finger_r" joint="finger_r" kp="100" ctrlrange="0 0.04" forcerange="-15 15"/>
  </actuator>
</mujoco>
"""


def build_model(spec: AssemblySpec, substeps: int = 25) -> mujoco.MjModel:
    """The MuJoCo model of ``spec`` (control step 0.1 s in ``substeps`` physics steps)."""
    xml = _XML.format(name=spec.name, dt=0.1 / substeps, palm=_PALM_HALF_Z,
                      sockets="\n    ".join(_socket_xml(s) for s in spec.sockets),
                      parts="\n    ".join(_part_xml(p) for p in spec.parts))
    return mujoco.MjModel.from_xml_string(xml)


# --- the env ---------------------------------------------------------------------------------


class AssemblyEnv(gym.Env[np.ndarray, np.ndarray]):
    """See the module docstring.

    :param task: the task: a name in ``SPECS`` (``"peg-insertion"``, ``"peg-and-cap"``,
        ``"two-pegs"``) or an :class:`AssemblySpec` of your own
    :param max_step: largest move of the end-effector target per control step (m)
    :param substeps: physics steps per 0.1 s control step (10 Hz)
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, task: AssemblySpec | str = PEG_INSERTION, max_step: float = 0.02,
                 substeps: int = 25, render_mode: str | None = None, width: int = 320,
                 height: int = 240) -> None:
        spec = get_spec(task)
        self.task = spec
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode, self._size, self._renderer = render_mode, (height, width), None
        self.model = build_model(spec, substeps)
        self.data = mujoco.MjData(self.model)
        self.max_step, self.substeps = max_step, substeps
        low = np.array([-0.3, -0.3, 0.0, -1.0], dtype=np.float32)
        high = np.array([0.3, 0.3, 0.3, 1.0], dtype=np.float32)
        self.action_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (spec.obs_dim,), np.float64)
        m = self.model
        self.parts = {p.name: p for p in spec.parts}
        self.sockets = {s.name: s for s in spec.sockets}
        for stage in spec.stages:
            if stage.part not in self.parts or stage.target not in {**self.parts,
                                                                    **self.sockets}:
                raise ValueError(f"stage {stage} names an unknown part or target")
            holes = [self.parts[stage.part].hole is not None,
                     stage.target in self.sockets or self.parts[stage.target].hole is not None]
            if sum(holes) != 1:
                raise ValueError(f"stage {stage}: exactly one of part and target must have a "
                                 "hole (a socket, or a part with hole=...)")
        self._body = {name: m.body(name).id for name in [*self.parts, *self.sockets, "hand"]}
        self._qpos = {name: m.joint(name).qposadr[0] for name in [*self.parts, "hand"]}
        self._hand_dof = m.joint("hand").dofadr[0]
        self._fingers = [m.joint("finger_l").qposadr[0], m.joint("finger_r").qposadr[0]]
        self._finger_geoms = np.array([m.geom("finger_l").id, m.geom("finger_r").id])
        # geom id -> index of the part it belongs to (-1: not a part), for the contact scan
        names = list(self.parts)
        self._part_of_geom = np.array([names.index(m.body(b).name)
                                       if m.body(b).name in self.parts else -1
                                       for b in m.geom_bodyid])
        self._done = 0

    # --- state ------------------------------------------------------------------------------

    def pos(self, name: str) -> np.ndarray:
        """Position of a part or a socket (the socket's floor centre)."""
        return self.data.xpos[self._body[name]].copy()

    @property
    def ee_pos(self) -> np.ndarray:
        return self.data.xpos[self._body["hand"]].copy()

    def place(self, name: str, xyz: np.ndarray) -> None:
        """Put a part upright at ``xyz`` (at rest), e.g. for tests or custom resets."""
        q = self.data.qpos
        i = self._qpos[name]
        q[i:i + 3] = xyz
        q[i + 3:i + 7] = [1, 0, 0, 0]
        dof = self.model.joint(name).dofadr[0]
        self.data.qvel[dof:dof + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def _extent(self, name: str) -> tuple[np.ndarray, float, float, float | None]:
        """xy centre, bottom and top z, and hole half side (None: solid) of a part/socket."""
        p = self.pos(name)
        if name in self.sockets:
            s = self.sockets[name]
            return p[:2], p[2], p[2] + s.height, s.inner
        part = self.parts[name]
        return p[:2], p[2] - part.half[2], p[2] + part.half[2], part.hole

    def overlap(self, stage: Stage) -> float:
        """Axial overlap of the stage's male and female parts (m), counted only while the male
        is inside the hole's clearance of its axis (−inf otherwise)."""
        a, b = self._extent(stage.part), self._extent(stage.target)
        male, female = (a, b) if a[3] is None else (b, a)
        male_half = self.parts[stage.part if a[3] is None else stage.target].half[0]
        clearance = female[3] - male_half
        # Inside, the walls allow at most the clearance (plus contact penetration, < 0.2 mm).
        if np.max(np.abs(male[0] - female[0])) > clearance + 2e-4:
            return -np.inf
        return min(male[2], female[2]) - max(male[1], female[1])

    def grasped(self) -> str | None:
        """The part both fingers touch, if any."""
        pairs = self.data.contact.geom                     # [ncon, 2] geom ids
        touched = []
        for finger in self._finger_geoms:
            hit = pairs[(pairs == finger).any(axis=1)].ravel()
            touched.append(set(self._part_of_geom[hit].tolist()) - {-1})
        both = touched[0] & touched[1]
        return list(self.parts)[min(both)] if both else None

    def _obs(self) -> np.ndarray:
        parts = [np.concatenate([self.pos(p), self.data.xquat[self._body[p]]])
                 for p in self.parts]
        vel = self.data.qvel[self._hand_dof:self._hand_dof + 3]
        width = _OPEN_GAP - sum(self.data.qpos[i] for i in self._fingers)
        return np.concatenate([*parts, *(self.pos(s) for s in self.sockets), self.ee_pos, vel,
                               [width]])

    def _info(self) -> dict[str, Any]:
        n = len(self.task.stages)
        stage = self.task.stages[min(self._done, n - 1)]
        depth = self.overlap(stage)
        return {"is_success": self._done == n, "subtasks_done": self._done, "n_subtasks": n,
                "grasped": self.grasped() is not None,
                "overlap": float(depth) if np.isfinite(depth) else -1.0,
                "agent_pos": self.ee_pos}

    # --- gym API ----------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        rng = self.np_random
        mujoco.mj_resetData(self.model, self.data)
        # FurnitureBench's "low" randomization: parts within ±1.5 cm of their nominal places.
        for s in self.task.sockets:
            xy = np.array(s.home) + rng.uniform(-RANDOMIZATION, RANDOMIZATION, 2)
            self.model.body_pos[self._body[s.name], :2] = xy
        q = self.data.qpos
        for p in self.task.parts:
            i = self._qpos[p.name]
            q[i:i + 3] = [*(np.array(p.home) + rng.uniform(-RANDOMIZATION, RANDOMIZATION, 2)),
                          p.half[2]]
            q[i + 3:i + 7] = [1, 0, 0, 0]
        hand = np.array([*rng.uniform(-0.02, 0.02, 2), 0.2])
        i = self._qpos["hand"]
        q[i:i + 3] = hand
        q[i + 3:i + 7] = [1, 0, 0, 0]
        self.data.mocap_pos[0] = hand
        self.data.ctrl[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self._done = 0
        return self._obs(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.clip(np.asarray(action, dtype=np.float64), self.action_space.low,
                    self.action_space.high)
        start = self.data.mocap_pos[0].copy()
        goal = start + np.clip(a[:3] - start, -self.max_step, self.max_step)
        # grip -1 -> fingers open (joint 0), 1 -> closed (joint 0.04: they meet in the middle)
        self.data.ctrl[:] = 0.02 * (a[3] + 1.0)
        for i in range(self.substeps):
            self.data.mocap_pos[0] = start + (goal - start) * (i + 1) / self.substeps
            mujoco.mj_step(self.model, self.data)
        reward = 0.0
        stages = self.task.stages
        # Subtasks count in order; one completed stays completed.
        while self._done < len(stages) and \
                self.overlap(stages[self._done]) >= stages[self._done].depth:
            self._done += 1
            reward += 1.0
        info = self._info()
        return self._obs(), reward, info["is_success"], False, info


    def render(self) -> np.ndarray | None:
        """An RGB frame ``[height, width, 3]`` from the front camera (``render_mode=
        "rgb_array"``; set ``MUJOCO_GL=egl`` for headless rendering). Shadows are off: on the
        CPU renderer they cost ~30× more than the rest of the frame."""
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, *self._size)
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        self._renderer.update_scene(self.data, camera="front")
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


# --- the scripted demonstrator ---------------------------------------------------------------


class ScriptedAssembler:
    """A scripted demonstrator with human-like variety, for any :class:`AssemblySpec`: per
    episode (seeded) the speed, hover and carry heights, a side waypoint (left or right: two
    approach paths), where along the part it grasps, pauses and small corrections differ.

    Per subtask: above the part, down around it, close, lift via the side waypoint, over the
    target (the carried part centred on it), a slow descent until the part is seated, then
    release and rise. ``act(obs)`` returns the next action; call ``reset(seed)`` per episode.
    """

    def __init__(self, task: AssemblySpec | str = PEG_INSERTION,
                 aim_offset: tuple[float, float] = (0.0, 0.0)) -> None:
        """:param aim_offset: a constant xy error of where it aims each part (m), for tests"""
        spec = self.task = get_spec(task)
        self.aim_offset = np.asarray(aim_offset, dtype=np.float64)
        names = [p.name for p in spec.parts]
        self._part_slice = {n: slice(7 * i, 7 * i + 3) for i, n in enumerate(names)}
        base = 7 * len(names)
        self._socket_slice = {s.name: slice(base + 3 * i, base + 3 * i + 3)
                              for i, s in enumerate(spec.sockets)}
        self._ee = slice(base + 3 * len(spec.sockets), base + 3 * len(spec.sockets) + 3)
        self.reset(None)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self.stage, self.phase, self.wait, self.stall = 0, 0, 0, 0
        self.speed = self.rng.uniform(0.6, 1.0)
        self.hover = self.rng.uniform(0.04, 0.08)
        self.carry = self.rng.uniform(0.12, 0.18)
        self.side = self.rng.choice([-1.0, 1.0]) * self.rng.uniform(0.0, 0.06)
        self.grasp_offset = self.rng.uniform(0.0, 0.008)
        self._last = np.zeros(4, dtype=np.float32)

    def _where(self, obs: np.ndarray, name: str) -> np.ndarray:
        sl = self._part_slice.get(name) or self._socket_slice[name]
        return obs[sl]

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.wait > 0:
            self.wait -= 1
            return self._last
        stages = self.task.stages
        stage = stages[min(self.stage, len(stages) - 1)]
        part = next(p for p in self.task.parts if p.name == stage.part)
        held, ee = self._where(obs, stage.part), obs[self._ee]
        top = held[2] + part.half[2]
        # Palm 12-20 mm above a peg's top; for a low part, fingers just clear of the table.
        grasp_z = max(top + 0.012 + self.grasp_offset,
                      _FINGER_REACH + 0.002 + self.grasp_offset / 2)
        step = 0.02 * self.speed
        grip = 1.0 if 2 <= self.phase <= 5 else -1.0
        if self.phase == 0:                       # above the part
            target = np.array([held[0], held[1], grasp_z + self.hover])
            if np.linalg.norm(target - ee) < 0.004:
                self.phase, self.wait = 1, int(self.rng.integers(0, 3))
        elif self.phase == 1:                     # down around it
            target = np.array([held[0], held[1], grasp_z])
            if abs(ee[2] - grasp_z) < 0.003:
                self.phase = 2
        elif self.phase == 2:                     # close
            target = np.array([held[0], held[1], grasp_z])
            self.phase, self.wait = 3, int(self.rng.integers(5, 8))
            self.lift = np.array([ee[0], ee[1] + self.side, ee[2] + self.carry])
        elif self.phase == 3:                     # lift, via a side waypoint
            target = self.lift
            if np.linalg.norm(ee - self.lift) < 0.005:
                self.phase = 4
        elif self.phase in (4, 5):                # over the target, then a slow descent
            aim = self._where(obs, stage.target)[:2] + self.aim_offset
            offset = held[:2] - ee[:2]
            target = np.array([aim[0] - offset[0], aim[1] - offset[1], ee[2]])
            if self.phase == 4:
                target[:2] += self.rng.normal(0.0, 0.0005, 2)   # hand steadiness
                if np.linalg.norm(held[:2] - aim) < 0.002:
                    self.phase, self.wait = 5, int(self.rng.integers(0, 4))
            else:
                target[2] -= 0.008
                step = 0.008
                # Seated when the part stops sinking although pushed down.
                self.stall = self.stall + 1 if abs(ee[2] - self._last[2]) > 0.004 else 0
                if self.stall >= 3:
                    self.phase, self.wait, self.stall = 6, int(self.rng.integers(3, 5)), 0
                    target = ee.copy()
                    grip = -1.0
        else:                                     # released: rise, then the next subtask
            target = np.array([ee[0], ee[1], 0.2])
            if ee[2] > 0.19:
                self.stage, self.phase = self.stage + 1, 0
        delta = np.clip(target - ee, -step, step)
        self._last = np.array([*(ee + delta), grip], dtype=np.float32)
        return self._last


# --- noise and demonstrations ----------------------------------------------------------------


def noise_groups(spec: AssemblySpec) -> dict[str, Any]:
    """The paper's Table I noise on ``spec``'s observation layout."""
    from tas_sb3.envs.noise import PAPER_NOISE, NoiseGroup

    def group(start: int, n: int, quantity: str, kind: str = "additive") -> NoiseGroup:
        return NoiseGroup(range(start, start + n), *PAPER_NOISE[quantity], kind=kind)

    groups = {}
    for i, p in enumerate(spec.parts):
        groups[f"{p.name}_position"] = group(7 * i, 3, "part_position")
        groups[f"{p.name}_rotation"] = group(7 * i + 3, 4, "part_rotation", "quaternion")
    base = 7 * len(spec.parts)
    for i, s in enumerate(spec.sockets):
        groups[f"{s.name}_position"] = group(base + 3 * i, 3, "part_position")
    ee = base + 3 * len(spec.sockets)
    groups["ee_position"] = group(ee, 3, "ee_position")
    groups["ee_linear_velocity"] = group(ee + 3, 3, "ee_linear_velocity")
    return groups


def make_noisy(task: AssemblySpec | str = PEG_INSERTION, **kwargs: Any) -> gym.Env:
    """``AssemblyEnv(task)`` seen through the paper's noise model (the noisy variant)."""
    from tas_sb3.envs.noise import ObservationNoise

    spec = get_spec(task)
    return ObservationNoise(AssemblyEnv(spec, **kwargs), noise_groups(spec))


def collect_demos(task: AssemblySpec | str, n_episodes: int, seed: int = 0,
                  noisy: bool = False) -> dict[str, np.ndarray]:
    """Scripted demonstrations: ``obs``, ``action`` (both per step) and ``episode_ends``
    (cumulative lengths, as the PushT data), successful episodes only (seeds ``seed``, ...;
    ``attempts`` counts all)."""
    spec = get_spec(task)
    env = make_noisy(spec) if noisy else AssemblyEnv(spec)
    demo = ScriptedAssembler(spec)
    obs_all, act_all, ends = [], [], []
    attempts = 0
    while len(ends) < n_episodes:
        episode_seed = seed + attempts
        attempts += 1
        obs, _ = env.reset(seed=episode_seed)
        demo.reset(episode_seed)
        ep_obs, ep_act = [], []
        for _ in range(spec.max_episode_steps):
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
