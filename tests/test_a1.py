"""The A1 env: its spaces, reward and termination as documented, and the shifts on it."""

import numpy as np
import pytest

from bosa import a1, envs
from bosa.errors import UserError
from bosa.evaluate import normalized_score
from bosa.zoo import collect


def reset(variant="a1", seed=0):
    env = envs.make(variant)
    return env, env.reset(seed=seed)[0]


def test_spaces_and_observation_layout():
    env, obs = reset()
    u = env.unwrapped
    assert env.action_space.shape == (12,) and np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    assert obs.shape == env.observation_space.shape == (46,)
    assert envs.spaces("a1") == (46, 12)
    part = {name: obs[s] for name, s in a1.OBS_LAYOUT.items()}
    assert part["height"][0] == pytest.approx(0.27)  # the home keyframe
    np.testing.assert_allclose(part["gravity"], [0, 0, -1], atol=1e-9)  # reset leaves the trunk upright
    np.testing.assert_array_equal(part["qpos"], u.data.qpos[7:])
    np.testing.assert_allclose(part["qpos"], u.home_qpos[7:], atol=a1.RESET_NOISE)
    np.testing.assert_array_equal(part["qvel"], u.data.qvel[6:])
    np.testing.assert_array_equal(part["filtered_action"], 0)
    action = np.linspace(-1, 1, 12)
    obs = env.step(action)[0]
    np.testing.assert_allclose(obs[a1.OBS_LAYOUT["filtered_action"]], (1 - a1.ACTION_FILTER) * action)


def test_the_joints_track_the_low_pass_filtered_action():
    env, _ = reset()
    u = env.unwrapped
    action = np.full(12, 0.4)
    for n in range(1, 6):
        obs = env.step(action)[0]
        filtered = (1 - a1.ACTION_FILTER**n) * action  # b_n of b_t = β b_{t-1} + (1 - β) a, b_0 = 0
        np.testing.assert_allclose(obs[a1.OBS_LAYOUT["filtered_action"]], filtered)
        np.testing.assert_allclose(u.data.ctrl, u.ctrl(filtered))
    env.step(-action)
    assert np.all(u.data.ctrl < u.ctrl(filtered))  # a reversed action moves the targets back, part of the way
    assert np.all(u.data.ctrl > u.ctrl(-action))


def test_action_is_a_clipped_offset_around_home():
    u = envs.make("a1").unwrapped
    np.testing.assert_array_equal(u.ctrl(np.zeros(12)), u.home_ctrl)
    np.testing.assert_allclose(u.ctrl(np.full(12, 0.1)), u.home_ctrl + 0.1 * a1.ACTION_SCALE)
    lo, hi = u.model.actuator_ctrlrange.T
    assert np.all(u.ctrl(np.full(12, 100.0)) == hi) and np.all(u.ctrl(np.full(12, -100.0)) == lo)


def test_reward_is_the_sum_of_its_documented_parts():
    env, _ = reset()
    u = env.unwrapped
    action = np.full(12, 0.3)
    xy = u.data.qpos[:2].copy()
    _, reward, terminated, _, info = env.step(action)
    vx, vy = (u.data.qpos[:2] - xy) / u.dt
    squared = 12 * ((1 - a1.ACTION_FILTER) * 0.3) ** 2  # |b|^2 of the filtered action
    assert u.dt == pytest.approx(0.02)
    assert info["forward"] == pytest.approx(vx)
    assert info["ctrl_cost"] == pytest.approx(a1.CTRL_COST * squared)
    assert info["drift_cost"] == pytest.approx(a1.DRIFT_COST * vy**2)
    assert reward == pytest.approx(vx + a1.ALIVE_BONUS - a1.CTRL_COST * squared - a1.DRIFT_COST * vy**2)
    assert not terminated


@pytest.mark.parametrize("fall", ["low", "tilted"])
def test_a_fallen_trunk_ends_the_episode(fall):
    env, _ = reset()
    u = env.unwrapped
    qpos = u.data.qpos.copy()
    if fall == "low":
        qpos[2] = 0.5 * a1.MIN_HEIGHT
    else:  # rolled 90 degrees about the forward axis, at standing height
        qpos[3:7] = [np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0]
    u.set_state(qpos, np.zeros(u.model.nv))
    assert u.fallen()
    assert env.step(np.zeros(12))[2]


def test_standing_still_lasts_1000_steps_and_is_truncated():
    env, _ = reset()
    for t in range(1, 1001):
        _, _, terminated, truncated, _ = env.step(np.zeros(12))
        assert not terminated
        if truncated:
            break
    assert t == 1000 and truncated


def noise_wrapper(env):
    while not isinstance(env, envs.JointNoiseWrapper):
        if not hasattr(env, "env"):
            return None
        env = env.env
    return env


def test_joint_preset_adds_seeded_noise_on_every_dim_of_the_source_only():
    assert noise_wrapper(envs.make("a1")) is None

    def noise(seed):
        env = envs.make("a1-joint")
        wrapper = noise_wrapper(env)
        assert wrapper.noise == envs.JointNoise("all", 0.05)
        env.reset(seed=seed)
        return np.stack([wrapper.action(np.zeros(12)) for _ in range(200)])

    assert np.all(np.abs(noise(3)) <= 0.05) and np.all(noise(3).std(0) > 0.02)
    np.testing.assert_array_equal(noise(3), noise(3))
    assert not np.allclose(noise(3), noise(4))

    def rollout(variant):
        env, obs = reset(variant, seed=1)
        return np.stack([obs] + [env.step(np.full(12, 0.2))[0] for _ in range(20)])

    assert not np.allclose(rollout("a1-joint"), rollout("a1"))


def test_shifts_edit_the_compiled_model():
    ref = envs.make("a1").unwrapped.model
    heavy = envs.make("a1-mass:trunk=0.8-friction=0.5").unwrapped.model
    assert heavy.body("trunk").mass[0] == pytest.approx(0.8 * ref.body("trunk").mass[0])
    np.testing.assert_allclose(heavy.geom_friction[:, 0], 0.5 * ref.geom_friction[:, 0])
    with pytest.raises(envs.ShiftError, match="a1 has no 'mass' preset"):
        envs.make("a1-mass")


def test_no_visual_assets_remain():
    model = a1.compile_model()
    assert model.nmesh == 0 and model.nq == 19 and model.nu == 12
    assert "trunk_A1" not in [model.texture(i).name for i in range(model.ntex)]


def test_normalized_score_waits_for_the_expert_reference_and_only_random_data_is_offered():
    assert np.isnan(normalized_score("a1-joint", 100.0))
    rows = {r["name"]: r["available"] for r in collect.list_names() if r["name"].startswith("a1")}
    assert len(rows) == 10 and {n for n, ok in rows.items() if ok == "yes"} == {"a1-random", "a1-joint-random"}
    assert collect.default_size("a1", "medium-expert") == 30_000 and collect.default_size("a1-joint", "medium-expert") == 2_000_000
    with pytest.raises(UserError, match="`bosa zoo train a1`, then `bosa zoo export a1`"):
        collect.load_named("a1-medium-expert")


def test_the_action_space_walks_an_open_loop_trot_as_the_readme_says():
    speed, steps, ret = a1.episode(envs.make("a1"), lambda obs, t: a1.trot(t, 1.0, 1.0, 2.5, 1), 250, 0)
    assert steps == 250 and speed > 0.8 and ret / steps > 1.5  # standing still earns at most 1 a step
