"""rgb_array rendering through every front end, video recording, and the plot command."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from finstab import FinStabEnv, FinStabVectorEnv, _core
from finstab.__main__ import main
from finstab.episode import record
from finstab.sb3 import FinStabVecEnv

H, W = _core.RENDER_HEIGHT_PX, _core.RENDER_WIDTH_PX
OFTEN = {"obstacles": {"mean_gap_s": [0.0, 2.0]}}


def _is_red(frame: np.ndarray) -> np.ndarray:
    """Pixels of an obstacle at its fin (the only saturated red the renderer draws)."""
    return (frame[..., 0] > 170) & (frame[..., 1] < 90) & (frame[..., 2] < 90)


def test_frames_are_uint8_rgb_of_the_default_size() -> None:
    env = FinStabEnv(render_mode="rgb_array")
    env.reset(seed=0)
    f = env.render()
    assert isinstance(f, np.ndarray) and f.dtype == np.uint8 and f.shape == (H, W, 3)
    assert f.shape[0] >= 400 and f.shape[1] >= 600, "at least 600 × 400 by default"
    assert env.metadata["render_modes"] == ["rgb_array"]
    assert env.metadata["render_fps"] == 10  # one frame per 0.1 s control step
    assert FinStabEnv(config="paper", render_mode="rgb_array").metadata["render_fps"] == 100
    small = FinStabEnv(render_mode="rgb_array", render_width_px=480, render_height_px=320)
    small.reset(seed=0)
    assert small.render().shape == (320, 480, 3)


def test_env_checker_passes_with_rendering() -> None:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*not having a spec.*")
        check_env(FinStabEnv(render_mode="rgb_array"))
    env = gym.make("finstab/FinStab-v0", render_mode="rgb_array")
    env.reset(seed=1)
    assert env.render().shape == (H, W, 3)
    check_env(env.unwrapped)


def test_frames_change_with_the_state_and_repeat_with_the_seed() -> None:
    def frames(seed: int) -> list[np.ndarray]:
        env = FinStabEnv(render_mode="rgb_array")
        env.reset(seed=seed)
        out = [env.render()]
        for k in range(30):
            env.step(np.array([np.sin(0.3 * k), -np.sin(0.3 * k)], np.float32))
            out.append(env.render())
        return out

    a, b = frames(5), frames(5)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert all(not np.array_equal(x, y) for x, y in zip(a, a[1:])), "every step moves something"
    assert not np.array_equal(a[10], frames(6)[10])
    # Rendering does not touch the simulation.
    env = FinStabEnv(render_mode="rgb_array")
    plain = FinStabEnv()
    o1, _ = env.reset(seed=3)
    o2, _ = plain.reset(seed=3)
    for _ in range(20):
        env.render()
        o1, *_ = env.step(np.array([0.5, 0.5], np.float32))
        o2, *_ = plain.step(np.array([0.5, 0.5], np.float32))
    np.testing.assert_array_equal(o1, o2)


def _is_orange(frame: np.ndarray) -> np.ndarray:
    """Pixels of an announced obstacle (translucent orange over the side views)."""
    r, g, b = (frame[..., k].astype(int) for k in range(3))
    return (r > 200) & (g > 150) & (g < 225) & (b < 160)


def test_the_obstacle_appears_only_while_one_is_near() -> None:
    env = FinStabEnv(render_mode="rgb_array", config=OFTEN)
    env.reset(seed=2)
    seen = {"active": 0, "warning": 0, "none": 0}
    for k in range(600):
        _, _, _, _, info = env.step(np.array([np.sin(0.05 * k), 0.0], np.float32))
        frame = env.render()
        red, orange = int(_is_red(frame).sum()), int(_is_orange(frame).sum())
        active, warning = bool(info["obstacle_active"]), bool(info["obstacle_warning"])
        big = info["obstacle_radius_m"] > 0.2
        if active and big:
            assert red > 20, f"step {k}: an obstacle at its fin is drawn red"
        if warning and big:
            assert orange > 20 and red == 0, f"step {k}: an announced obstacle is drawn orange"
        if not active:
            assert red == 0, f"step {k}: no obstacle at a fin, no red"
        if not (active or warning):
            assert orange == 0, f"step {k}: no obstacle near, no orange"
        seen["active" if active else "warning" if warning else "none"] += 1
    assert min(seen.values()) > 10, seen
    calm = FinStabEnv(render_mode="rgb_array", obstacles_enabled=False)
    calm.reset(seed=2)
    for _ in range(100):
        calm.step(np.zeros(2, np.float32))
        assert not _is_red(calm.render()).any()


def test_vector_render_matches_single_envs_and_selects_envs() -> None:
    n = 4
    v = FinStabVectorEnv(n, render_mode="rgb_array", config=OFTEN)
    singles = [FinStabEnv(render_mode="rgb_array", config=OFTEN) for _ in range(n)]
    v.reset(seed=10)
    for i, e in enumerate(singles):
        e.reset(seed=10 + i)
    for k in range(40):
        a = np.array([[np.sin(0.1 * k + i), 0.2] for i in range(n)], np.float32)
        v.step(a)
        for i, e in enumerate(singles):
            e.step(a[i])
    frames = v.render()
    assert isinstance(frames, tuple) and len(frames) == n
    for f, e in zip(frames, singles):
        np.testing.assert_array_equal(f, e.render())
    sel = v.render_frames([3, 1, 3])
    assert sel.shape == (3, H, W, 3) and sel.dtype == np.uint8
    np.testing.assert_array_equal(sel[0], frames[3])
    np.testing.assert_array_equal(sel[1], frames[1])
    np.testing.assert_array_equal(sel[2], frames[3])
    np.testing.assert_array_equal(v.render_frames(np.array([2])), np.stack([frames[2]]))
    # The thread count does not change a pixel.
    v1 = FinStabVectorEnv(n, render_mode="rgb_array", config=OFTEN, num_threads=1)
    v2 = FinStabVectorEnv(n, render_mode="rgb_array", config=OFTEN, num_threads=2)
    v1.reset(seed=10)
    v2.reset(seed=10)
    np.testing.assert_array_equal(v1.render_frames(), v2.render_frames())


def test_sb3_images_and_tiles() -> None:
    env = FinStabVecEnv(4, render_mode="rgb_array")
    env.reset()
    imgs = env.get_images()
    assert len(imgs) == 4 and all(i.shape == (H, W, 3) for i in imgs)
    big = env.render()
    assert big.shape == (2 * H, 2 * W, 3)  # SB3 tiles 4 frames 2 × 2
    assert env.metadata["render_fps"] == 10
    assert env.env_method("render", indices=[2])[0].shape == (H, W, 3)
    np.testing.assert_array_equal(env.env_method("render", indices=[2])[0], imgs[2])
    plain = FinStabVecEnv(2)
    plain.reset()
    with pytest.warns(UserWarning):
        assert plain.get_images() == [None, None]


def test_render_without_a_mode_warns_and_returns_none() -> None:
    env = FinStabEnv()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
    v = FinStabVectorEnv(2)
    v.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert v.render() == (None, None)
    assert v.render_frames([1]).shape == (1, H, W, 3)  # explicit frames always work


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        ({"render_mode": "human"}, ValueError, "HumanRendering"),
        ({"render_mode": "rgb"}, ValueError, "render_mode"),
        ({"render_width_px": 100}, ValueError, "render_width_px"),
        ({"render_height_px": 5000}, ValueError, "render_height_px"),
        ({"render_width_px": 600.0}, TypeError, "render_width_px"),
    ],
)
def test_bad_render_arguments(kwargs, exc, match) -> None:
    for cls in (FinStabEnv, FinStabVectorEnv, FinStabVecEnv):
        with pytest.raises(exc, match=match):
            cls(**kwargs)


def test_bad_render_calls_change_nothing() -> None:
    env = FinStabEnv(render_mode="rgb_array")
    with pytest.raises(ValueError, match="reset"):
        env.render()  # before reset
    v = FinStabVectorEnv(2, render_mode="rgb_array")
    v.reset(seed=0)
    before = v.render_frames()
    for bad, exc in (([2], ValueError), ([-1], ValueError), ([0.5], TypeError), ([True], TypeError)):
        with pytest.raises(exc, match="indices"):
            v.render_frames(bad)
    np.testing.assert_array_equal(v.render_frames(), before)
    assert v.render_frames([]).shape == (0, H, W, 3)


def test_record_video_writes_an_mp4(tmp_path) -> None:
    import moviepy  # noqa: F401  (the dev extra installs it: no skip)
    from gymnasium.wrappers import RecordVideo

    env = gym.make("finstab/FinStab-v0", render_mode="rgb_array", max_episode_steps=30)
    env = RecordVideo(env, str(tmp_path / "videos"), episode_trigger=lambda e: e == 0, disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, te, tr, _ = env.step(env.action_space.sample())
        done = te or tr
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


def test_vec_video_recorder_writes_an_mp4(tmp_path) -> None:
    import moviepy  # noqa: F401  (the dev extra installs it: no skip)
    from stable_baselines3.common.vec_env import VecNormalize, VecVideoRecorder

    venv = VecNormalize(FinStabVecEnv(2, render_mode="rgb_array"))
    rec = VecVideoRecorder(venv, str(tmp_path), record_video_trigger=lambda s: s == 0, video_length=20)
    assert rec.frames_per_sec == 10
    rec.reset()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(25):
            rec.step(np.zeros((2, 2), np.float32))
    rec.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000


def test_the_python_recorder_replays_the_rust_rollout() -> None:
    from finstab.baselines import make_policy

    rust = make_policy("rbf-coop", 1, "realistic").rollout(steps=300, seed=4)
    py = record("rbf-coop", "realistic", seed=4, steps=300, frame_steps=[-1, 150])
    for key in ("time_s", "roll_rad", "passive_roll_rad", "fin_angle_rad", "fin_command_rad", "wave_moment_nm",
                "obstacle_active", "obstacle_warning", "valid"):
        np.testing.assert_array_equal(py[key], rust[key], err_msg=key)
    np.testing.assert_allclose(py["allowed_rad"], rust["allowed_rad"], atol=1e-6)
    assert set(py["frames"]) == {-1, 150} and py["frames"][150].shape == (H, W, 3)


def test_plot_command_writes_the_plot_and_frames(tmp_path, capsys) -> None:
    out = tmp_path / "ep.png"
    assert main(["plot", "--policy", "rbf-coop", "pid", "--config", "realistic", "--seed", "0",
                 "--out", str(out), "--frames"]) == 0
    text = capsys.readouterr().out
    assert "rbf-coop" in text and "pid" in text
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000
    frames = sorted(p.name for p in tmp_path.glob("ep_*.png"))
    assert "ep_max_roll.png" in frames and "ep_encounter.png" in frames
    import matplotlib.image as mpimg

    img = mpimg.imread(tmp_path / "ep_encounter.png")
    assert img.shape[:2] == (H, W)


def test_make_vec_renders_alike_in_every_vectorization_mode() -> None:
    frames = {}
    for mode in ("vector_entry_point", "sync"):
        v = gym.make_vec("finstab/FinStab-v0", num_envs=2, vectorization_mode=mode, render_mode="rgb_array")
        v.reset(seed=0)
        for _ in range(5):
            v.step(np.full((2, 2), 0.3, np.float32))
        frames[mode] = v.render()
        assert v.metadata["render_fps"] == 10
    for a, b in zip(frames["vector_entry_point"], frames["sync"]):
        np.testing.assert_array_equal(a, b)
