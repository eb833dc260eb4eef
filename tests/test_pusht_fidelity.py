"""PushT against the human demonstrations it was recorded with, and against the original's
rasterisation rules.

States, keypoints and actions come from the bundled low-dim copy of the demonstrations; the
image test needs the zarr store in ``../shared`` and is skipped without it.
"""

from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import MultiPolygon, Polygon

from tas_sb3.data import ReplayBuffer, load_pusht_demos
from tas_sb3.envs import PushTEnv
from tas_sb3.envs.pusht import replay_open_loop
from tas_sb3.envs.pusht_geometry import GOAL_POSE, coverage, keypoints_world
from tas_sb3.envs.pusht_render import PushTRenderer, _line_row_spans, _line_runs, _quad_spans

ZARR = Path(__file__).resolve().parents[1].parent / "shared/data/pusht/pusht_cchi_v7_replay.zarr"
REPLAY_STEPS = (1, 5, 10, 25, 50)


@pytest.fixture(scope="module")
def demos():
    return load_pusht_demos()


@pytest.fixture(scope="module")
def replays(demos):
    """Every demonstration replayed open-loop from its first recorded state: (replayed states,
    recorded states, replayed coverage)."""
    env = PushTEnv()
    out = []
    for e in range(demos.n_episodes):
        ep = demos.episode(e)
        states, covers = replay_open_loop(env, ep["state"][0], ep["action"])
        out.append((states, ep["state"].astype(np.float64), covers))
    return out


def test_keypoints_match_recorded(demos):
    state, recorded = demos["state"].astype(np.float64), demos["keypoint"]
    t = np.arange(len(state)) - np.repeat(demos.episode_starts, np.diff(
        np.concatenate([demos.episode_starts, [len(state)]])))
    # the first records of episodes starting in contact disagree with their states (FACTS)
    rows = np.flatnonzero(t >= 3)
    err = max(np.abs(keypoints_world(*state[i, 2:]) - recorded[i]).max() for i in rows)
    assert err < 0.5


def _shapely_t(x: float, y: float, angle: float) -> MultiPolygon:
    """The T as the original built it for its reward: two polygons, rotated then moved."""
    c, s = np.cos(angle), np.sin(angle)
    boxes = ([(-60, 0), (60, 0), (60, 30), (-60, 30)], [(-15, 30), (15, 30), (15, 120), (-15, 120)])
    return MultiPolygon([Polygon([(c * u - s * v + x, s * u + c * v + y) for u, v in b])
                         for b in boxes])


def test_coverage_matches_exact_polygons(demos):
    goal = _shapely_t(*GOAL_POSE)
    rng = np.random.default_rng(0)
    near = np.array(GOAL_POSE) + rng.normal(0, [15, 15, 0.4], size=(300, 3))
    poses = np.concatenate([demos["state"][::40, 2:].astype(np.float64), near])
    for pose in poses:
        expected = goal.intersection(_shapely_t(*pose)).area / goal.area
        assert abs(coverage(*pose) - expected) < 1e-6


def test_reward_and_success_follow_coverage(demos):
    env = PushTEnv()
    ep = demos.episode(0)
    env.reset(options={"reset_to_state": ep["state"][0]})
    for action in ep["action"][:60]:
        obs, reward, terminated, _, info = env.step(action)
        assert reward == pytest.approx(np.clip(info["coverage"] / 0.95, 0, 1))
        assert terminated == info["is_success"] == (info["coverage"] > 0.95)
        assert info["coverage"] == pytest.approx(coverage(*obs[2:].astype(np.float64)), abs=1e-4)


def test_reset_reproduces_every_first_state(demos):
    env = PushTEnv()
    for e in range(demos.n_episodes):
        first = demos.episode(e)["state"][0]
        np.testing.assert_array_equal(env.reset(options={"reset_to_state": first})[0], first)


def block_errors(replays, step: int) -> np.ndarray:
    """Block position error (px) after ``step`` replayed actions, over the episodes that long."""
    return np.array([np.hypot(*(s[step, 2:4] - r[step, 2:4])) for s, r, _ in replays
                     if len(r) > step])


def test_replay_reproduces_demonstrations(replays):
    assert len(replays) == 206
    for step in REPLAY_STEPS:
        err = block_errors(replays, step)
        # the bar is median 0.1 px / p90 1 px; this environment gets ~1e-5
        assert np.median(err) < 1e-3 and np.percentile(err, 90) < 1e-3, step
    assert block_errors(replays, 50).max() < 0.05


def test_replayed_episodes_reach_the_recorded_outcomes(replays):
    """In the original, 7 of the 206 replays cross 0.95 coverage, each only with its final
    action, and the median best coverage is 0.897 (FACTS)."""
    crossed = [c for _, _, c in replays if c.max() > 0.95]
    assert len(crossed) == 7
    assert all(c[:-1].max() <= 0.95 for c in crossed)
    assert np.median([c.max() for _, _, c in replays]) == pytest.approx(0.897, abs=1e-3)
    worst = max(np.hypot(*(s[1:len(r), 2:4] - r[1:, 2:4]).T).max() for s, r, _ in replays)
    assert worst < 1.0  # over all 25,650 recorded steps


def test_contact_counts_match_recorded(demos):
    env = PushTEnv()
    agree = total = 0
    for e in range(0, demos.n_episodes, 3):
        ep = demos.episode(e)
        env.reset(options={"reset_to_state": ep["state"][0]})
        for t, action in enumerate(ep["action"][:-1]):
            agree += env.step(action)[-1]["n_contacts"] == ep["n_contacts"][t + 1, 0]
            total += 1
    assert agree / total > 0.95


@pytest.mark.skipif(not ZARR.exists(), reason=f"demonstration images not found at {ZARR}")
def test_render_matches_recorded_images():
    buf = ReplayBuffer(ZARR)
    rows = np.sort(np.random.default_rng(0).choice(buf.n_steps, 240, replace=False))
    states = buf.read_rows("state", rows).astype(np.float64)
    images = buf.read_rows("img", rows)
    renderer = PushTRenderer(96)
    mae = np.mean([np.abs(renderer.render(s[:2], s[2:]).astype(float) - img).mean()
                   for s, img in zip(states, images, strict=True)])
    # the bar is 0.3 (0–255 scale); the emulation measures ~0.003
    assert mae < 0.02


@pytest.mark.parametrize("size", [96, 160, 480])  # resize tables of 9 / 25 phases, per pixel
def test_pixels_equal_cv2_resize_of_canvas(size):
    cv2 = pytest.importorskip("cv2")
    small, canvas = PushTRenderer(size), PushTRenderer(512)
    rng = np.random.default_rng(1)
    for _ in range(40 if size == 96 else 10):
        agent = rng.uniform(-5, 517, 2)  # the agent may leave the arena
        block = (*rng.uniform(60, 450, 2), rng.uniform(-7, 7))
        expected = cv2.resize(canvas.render(agent, block), (size, size))
        np.testing.assert_array_equal(small.render(agent, block), expected)


def _scene_walk(rng: np.random.Generator, n: int):
    """Agent and block poses as an episode sees them: small pushes, sub-pixel drifts, rotations
    through 45° and axis-aligned poses, jumps (resets), the walls and leaving the canvas."""
    block = np.array([256.0, 300.0, 0.0])
    for i in range(n):
        kind = i % 10
        if kind == 0:
            block = np.array([*rng.uniform(60, 450, 2), rng.uniform(-7, 7)])
        elif kind == 1:
            block = np.array([*rng.uniform(-90, 600, 2), rng.uniform(-7, 7)])
        elif kind == 2:
            block = np.array([*rng.uniform(60, 450, 2), rng.choice([0, 0.5, 1, 1.5]) * np.pi])
        elif kind == 3:
            block = block + rng.normal(0, [0.05, 0.05, 1e-4])
        else:
            block = block + rng.normal(0, [2, 2, 0.03])
        yield rng.uniform(-20, 532, 2), tuple(block)


@pytest.mark.parametrize("size", [96, 512])
def test_incremental_render_equals_fresh_render(size):
    """The kept block layer (skipped when the rounded geometry is unchanged, repainted over the
    old and new boxes otherwise) gives what a renderer drawing the scene from scratch gives."""
    rng = np.random.default_rng(2)
    renderer = PushTRenderer(size)
    for agent, block in _scene_walk(rng, 120 if size == 96 else 30):
        np.testing.assert_array_equal(renderer.render(agent, block),
                                      PushTRenderer(size).render(agent, block))


def test_line_row_spans_match_pygame_walk():
    rng = np.random.default_rng(3)
    for i in range(400):
        p1 = rng.integers(10, 90, 2)
        if i % 5 == 0:  # horizontal, vertical and 45° lines
            p1 = rng.integers(30, 70, 2)
            p2 = p1 + [(25, 0), (0, -25), (-25, 25), (17, 17)][i // 5 % 4]
        else:
            p2 = rng.integers(10, 90, 2)
        if (p1 == p2).all():
            continue
        expected = np.zeros((100, 100), bool)
        steep = abs(p2 - p1)[0] <= abs(p2 - p1)[1]
        for x, y in _bresenham(*p1.tolist(), *p2.tolist()):
            if steep:
                expected[y, x - 1 : x + 3] = True
            else:
                expected[y - 1 : y + 3, x] = True
        lo, hi = _line_row_spans(p1[None].astype(np.float32), p2[None].astype(np.float32),
                                 np.arange(100, dtype=np.float32))
        np.testing.assert_array_equal(_spans_to_mask(lo[0], hi[0], 100), expected)


def _bresenham(x1: int, y1: int, x2: int, y2: int) -> list[tuple[int, int]]:
    """pygame 2's line walk, as in its draw.c."""
    dx, sx = abs(x2 - x1), 1 if x1 < x2 else -1
    dy, sy = abs(y2 - y1), 1 if y1 < y2 else -1
    err, points = dx // 2 if dx > dy else -(dy // 2), []  # C's (dx > dy ? dx : -dy) / 2
    while True:
        points.append((x1, y1))
        if (x1, y1) == (x2, y2):
            return points
        e2 = err
        if e2 > -dx:
            err, x1 = err - dy, x1 + sx
        if e2 < dy:
            err, y1 = err + dx, y1 + sy


def _spans_to_mask(lo: np.ndarray, hi: np.ndarray, size: int) -> np.ndarray:
    cols = np.arange(size)
    return (cols >= lo[:, None]) & (cols <= hi[:, None])


def test_line_runs_match_pygame_walk():
    rng = np.random.default_rng(0)
    for _ in range(300):
        p1, p2 = rng.integers(10, 90, 2), rng.integers(10, 90, 2)
        steep = abs(p2 - p1)[0] <= abs(p2 - p1)[1]
        expected = np.zeros((100, 100), bool)
        for x, y in _bresenham(*p1.tolist(), *p2.tolist()):
            if steep:
                expected[y, x - 1 : x + 3] = True  # 4 px wide: width // 2 - 1 left, 2 right
            else:
                expected[y - 1 : y + 3, x] = True
        # _line_runs takes (minor, major) end points: (x, y) if steep, else (y, x)
        order = slice(None) if steep else slice(None, None, -1)
        lo, hi = _line_runs(p1[None, order].astype(np.float32), p2[None, order].astype(np.float32),
                            np.arange(100, dtype=np.float32))
        mask = _spans_to_mask(lo[0], hi[0], 100)
        np.testing.assert_array_equal(mask if steep else mask.T, expected)


def _fillpoly(xs: list[int], ys: list[int], size: int) -> np.ndarray:
    """pygame 2's draw_fillpoly, as in its draw.c."""
    mask = np.zeros((size, size), bool)
    miny, maxy, n = min(ys), max(ys), len(xs)
    for y in range(miny, maxy + 1):
        hits = []
        for i in range(n):
            y1, y2, x1, x2 = ys[i - 1], ys[i], xs[i - 1], xs[i]
            if y1 == y2:
                continue
            if y1 > y2:
                y1, y2, x1, x2 = y2, y1, x2, x1
            if y1 <= y < y2 or (y == maxy and y2 == maxy):
                num = (y - y1) * (x2 - x1)
                hits.append(int(num / (y2 - y1)) + x1)  # C division truncates toward zero
        hits.sort()
        for a, b in zip(hits[::2], hits[1::2], strict=True):
            mask[y, a : b + 1] = True
    for i in range(n):
        if miny < ys[i] == ys[i - 1] < maxy:
            mask[ys[i], min(xs[i], xs[i - 1]) : max(xs[i], xs[i - 1]) + 1] = True
    return mask


def test_quad_spans_match_pygame_fillpoly():
    rng = np.random.default_rng(0)
    for _ in range(300):
        centre, half = rng.uniform(40, 80, 2), rng.uniform(1, 25, 2)
        angle = rng.uniform(0, np.pi)
        corners = np.array([(-1, -1), (1, -1), (1, 1), (-1, 1)]) * half
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        quad = np.rint(corners @ rot.T + centre).astype(int)
        lo, hi = _quad_spans(quad[None].astype(np.float32), np.arange(128, dtype=np.float32))
        expected = _fillpoly(quad[:, 0].tolist(), quad[:, 1].tolist(), 128)
        np.testing.assert_array_equal(_spans_to_mask(lo[0], hi[0], 128), expected)


def test_renderer_rejects_sizes_without_a_short_period():
    with pytest.raises(ValueError, match="gcd"):
        PushTRenderer(84)
