"""Rendering: rgb_array frames with no display, nothing allocated without a render_mode, and
videos through gymnasium.wrappers.RecordVideo."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from registry_cases import REGISTERED

import rmp_gym  # noqa: F401

ENVS = REGISTERED


def assert_nontrivial(frame):
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape[0] >= 256 and frame.shape[1] >= 256
    colors = np.unique(frame.reshape(-1, 3)[::7], axis=0)
    assert len(colors) > 20  # arena, robots in several colours, text, V strip
    white = np.all(frame > 245, axis=2).mean()
    assert 0.3 < white < 0.99  # mostly background, but something drawn


@pytest.mark.parametrize(("env_id", "kwargs"), ENVS)
def test_rgb_array_frames(env_id, kwargs):
    env = gym.make(env_id, render_mode="rgb_array", **kwargs)
    env.reset(seed=0)
    first = env.render()
    assert_nontrivial(first)
    for _ in range(20):
        env.step(env.action_space.sample())
    frame = env.render()
    assert_nontrivial(frame)
    assert frame.shape == first.shape and not np.array_equal(frame, first)
    assert env.metadata["render_fps"] == round(1 / env.unwrapped.core.dt)
    env.close()


def test_nothing_is_allocated_without_render_mode():
    env = gym.make("rmp_gym/GoalReaching2D-v0")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    core = env.unwrapped.core
    assert core.recorder is None and env.unwrapped._renderer is None
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.unwrapped.render() is None


def test_vector_env_renders_one_frame_per_env():
    env = gym.make_vec(
        "rmp_gym/FormationPreservation-v0",
        num_envs=2,
        vectorization_mode="vector_entry_point",
        render_mode="rgb_array",
    )
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frames = env.render()
    assert isinstance(frames, list) and len(frames) == 2
    for f in frames:
        assert_nontrivial(f)
    assert not np.array_equal(frames[0], frames[1])


def test_record_video_writes_a_file(tmp_path):
    env = gym.make("rmp_gym/GoalReaching2D-v0", render_mode="rgb_array", max_episode_steps=15)
    env = gym.wrappers.RecordVideo(
        env,
        video_folder=str(tmp_path / "videos"),
        episode_trigger=lambda e: True,
        disable_logger=True,
    )
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        done = term or trunc
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000


def test_human_mode_without_a_display_warns_once_and_draws_off_screen(headless, monkeypatch):
    """No display: one warning (naming the fixes) at make time, none per step; every reset
    and step still draws the frame, off screen, and no window is opened or waited on."""
    import matplotlib.pyplot as plt

    def no_pause(interval):
        raise AssertionError("plt.pause called without a display")

    monkeypatch.setattr(plt, "pause", no_pause)
    figures = set(plt.get_fignums())
    with pytest.warns(UserWarning, match="render_mode='rgb_array'.*DISPLAY.*MPLBACKEND") as w:
        env = gym.make("rmp_gym/GoalReaching2D-v0", render_mode="human")
    assert len([x for x in w if "needs a display" in str(x.message)]) == 1
    twin = gym.make("rmp_gym/GoalReaching2D-v0", render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.reset(seed=0)
        twin.reset(seed=0)
        for _ in range(3):
            action = env.action_space.sample()
            env.step(action)
            twin.step(action)
        assert env.render() is None
    renderer = env.unwrapped._renderer
    assert renderer is not None and renderer.window is None
    np.testing.assert_array_equal(np.asarray(renderer.canvas.buffer_rgba())[..., :3], twin.render())
    assert set(plt.get_fignums()) == figures
    env.close()


def test_human_mode_shows_every_step_in_a_window(desktop_human):
    """With the display check passed (as on a desktop), every reset and step draws the
    rgb_array frame into one pyplot window, paced at render_fps; close() closes it."""
    import matplotlib.pyplot as plt

    pauses = desktop_human
    env = gym.make("rmp_gym/GoalReaching2D-v0", render_mode="human")
    twin = gym.make("rmp_gym/GoalReaching2D-v0", render_mode="rgb_array")
    env.reset(seed=0)
    twin.reset(seed=0)
    for _ in range(3):
        action = env.action_space.sample()
        env.step(action)
        twin.step(action)
    assert env.render() is None
    assert len(pauses) == 5 and pauses[0] == pytest.approx(1 / env.metadata["render_fps"])
    window = env.unwrapped._renderer.window
    assert plt.fignum_exists(window.number) and len(plt.get_fignums()) >= 1
    shown = env.unwrapped._renderer.image.get_array()
    np.testing.assert_array_equal(shown, twin.render())
    env.close()
    assert not plt.fignum_exists(window.number)


def test_vector_envs_render_frames_only():
    with pytest.raises(ValueError, match=r"render_mode must be None or one of \['rgb_array'\]"):
        gym.make_vec(
            "rmp_gym/GoalReaching2D-v0",
            num_envs=2,
            vectorization_mode="vector_entry_point",
            render_mode="human",
        )
