import functools
import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import endotwin
from conftest import SHORT


def test_check_env_physics_only():
    env = endotwin.make("task1", seed=3, physics_only=True, **SHORT)
    check_env(env, skip_render_check=True)
    assert set(env.observation_space.spaces) == {"shape", "motors"}


def test_check_env_camera_with_true_depth_and_render():
    env = endotwin.make("task1", seed=3, true_depth=True, render_mode="rgb_array", **SHORT)
    check_env(env)
    obs, info = env.reset(seed=5)
    assert obs["image"].dtype == np.uint8 and obs["image"].shape == (128, 128, 3)
    assert obs["image"].std() > 1.0, "the camera sees the lumen, not a flat image"
    assert obs["true_depth"].shape == (128, 128) and np.isfinite(obs["true_depth"]).all()
    assert np.array_equal(env.render(), obs["image"])
    # The truth is kept apart from what a robot could know.
    assert "progress_m" in info["truth"] and "progress_m" not in info["robot"]


def _rollout(env, seed, n=15):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(0)
    frames, rewards = [obs], []
    for _ in range(n):
        obs, r, term, trunc, info = env.step(rng.uniform([-1, -1, 0], [1, 1, 1]).astype(np.float32))
        frames.append(obs)
        rewards.append(r)
        if term or trunc:
            break
    return frames, rewards


def _same(a, b):
    return all(np.array_equal(x[k], y[k]) for x, y in zip(a, b) for k in x) and len(a) == len(b)


def test_same_seed_same_observations_and_rewards():
    a = _rollout(endotwin.make("task2", seed=11, **SHORT), 4)
    b = _rollout(endotwin.make("task2", seed=99, **SHORT), 4)
    assert _same(a[0], b[0]) and a[1] == b[1], "reset(seed=4) fixes the episode whatever the make seed"
    c = _rollout(endotwin.make("task2", seed=11, **SHORT), 5)
    assert not _same(a[0], c[0]), "another seed gives other noise draws"
    # Insertion moved the scope: rewards are not all zero.
    assert any(abs(r) > 0 for r in a[1])


def test_reset_without_seed_follows_the_env_stream():
    e1 = endotwin.make("task1", seed=8, physics_only=True, **SHORT)
    e2 = endotwin.make("task1", seed=8, physics_only=True, **SHORT)
    for e in (e1, e2):
        e.reset()
        e.reset()
    a, b = e1.step([0.2, 0.1, 1.0])[0], e2.step([0.2, 0.1, 1.0])[0]
    assert all(np.array_equal(a[k], b[k]) for k in a)


def test_episode_ends_on_the_goal_or_the_time_limit():
    env = endotwin.make("task1", seed=2, physics_only=True, goal_advance_m=0.003, time_limit_s=3.0)
    env.reset()
    for k in range(200):
        _, _, term, trunc, info = env.step([0.0, 0.0, 1.0])
        if term or trunc:
            break
    assert term and info["success"], info["reason"]
    assert info["truth"]["progress_m"] >= info["truth"]["goal_m"]
    env = endotwin.make("task1", seed=2, physics_only=True, goal_advance_m=0.5, time_limit_s=0.5)
    env.reset()
    steps = 0
    while True:
        _, _, term, trunc, info = env.step([0.0, 0.0, 0.0])
        steps += 1
        if term or trunc:
            break
    assert trunc and not term and info["reason"] == "time limit reached"
    assert steps == math.floor(0.5 * 30)


def test_vector_envs():
    fns = [functools.partial(endotwin.make, "task1", seed=s, physics_only=True, **SHORT) for s in (1, 2)]
    venv = gym.vector.SyncVectorEnv(fns)
    obs, _ = venv.reset(seed=[1, 2])
    assert obs["motors"].shape == (2, 6)
    obs, r, term, trunc, info = venv.step(np.array([[0, 0, 1], [0.5, -0.5, 1]], dtype=np.float32))
    assert r.shape == (2,)
    venv.close()
    avenv = gym.vector.AsyncVectorEnv(fns, context="spawn")
    aobs, _ = avenv.reset(seed=[1, 2])
    assert np.array_equal(aobs["shape"], venv_obs_shape(fns))
    avenv.close()


def venv_obs_shape(fns):
    v = gym.vector.SyncVectorEnv(fns)
    o, _ = v.reset(seed=[1, 2])
    v.close()
    return o["shape"]


@pytest.mark.parametrize("method", ["planning", "no-planning"])
def test_a_short_episode_of_each_controller(method):
    # 12 s: the controller explores without inserting for about 10.3 s (issue 19's identification).
    env = endotwin.make("task1", seed=1, depth="oracle", goal_advance_m=0.004, time_limit_s=12.0)
    nav = endotwin.Navigator(method)
    start = env.reset()[1]["truth"]["insertion_m"]
    res = endotwin.run_episode(env, nav)
    rep = nav.report()
    assert rep["supervisor_mode"] != "" and rep["law"] != ""
    assert res["steps"] > 10
    assert env.unwrapped._last["truth"]["insertion_m"] > start + 0.002, (res, rep)
    # A second episode rebuilds the controller and runs the same way for the same seed.
    res2 = endotwin.run_episode(env, endotwin.Navigator(method), seed=1)
    again = endotwin.run_episode(env, nav, seed=1)
    assert res2 == again


def test_bad_input_is_a_python_exception():
    with pytest.raises(ValueError, match="bogus"):
        endotwin.make("task1", overrides={"camera": {"bogus": 1}})
    with pytest.raises(ValueError, match="no_such_file.toml"):
        endotwin.make("/tmp/no_such_file.toml")
    with pytest.raises(ValueError, match="fps"):
        endotwin.make("task1", overrides={"camera": {"fps": -1.0}})
    with pytest.raises(ValueError, match="unknown weight"):
        endotwin.make("task1", reward={"speed": 1.0})
    with pytest.raises(ValueError, match="method"):
        endotwin.make("task1", method="teleport")
    env = endotwin.make("task1", physics_only=True, **SHORT)
    env.reset()
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="not finite"):
        env.step([0.0, float("nan"), 0.0])
    with pytest.raises(ValueError, match="camera"):
        endotwin.Navigator().act(env)
    # The env still works after the bad calls.
    env.step([0.0, 0.0, 1.0])


def test_reward_is_configurable_and_its_parts_add_up():
    env = endotwin.make("task1", seed=4, physics_only=True, reward={"force_per_n_s": 10.0}, **SHORT)
    env.reset()
    for _ in range(10):
        _, r, _, _, info = env.step([0.5, 0.0, 1.0])
        p = info["reward_parts"]
        assert abs(r - (p["progress"] - p["force"] - p["energy"])) < 1e-12
        assert p["force"] >= 0 and p["energy"] >= 0


def test_the_installed_package_carries_its_scenarios_and_weights():
    # The wheel holds copies of scenarios/ and assets/ (not links into a checkout) and tells the
    # Rust side where they are, so the package works without the checkout it was built from.
    import os
    from pathlib import Path

    data = Path(endotwin.__file__).resolve().parent / "data"
    assert os.environ["ENDOTWIN_DATA"] == str(data)
    for f in ["scenarios/task1.toml", "scenarios/task2.toml", "scenarios/task3.toml",
              "assets/vden-small-int8.onnx", "assets/vden-small.onnx"]:
        assert (data / f).is_file(), f
    assert "site-packages" in str(data) and not (data / "scenarios").is_symlink()
