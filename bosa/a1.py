"""Unitree A1 forward locomotion: the paper's quadruped, as a Gymnasium MuJoCo env.

The model is MuJoCo Menagerie's A1 (``bosa/assets/unitree_a1``), compiled without its visual
meshes and texture, which are not shipped: every collision geom is a primitive, so the physics
is the same. Its 12 position actuators (kp 100) track joint targets.

* Action ``a`` in [-1, 1]^12, low-pass filtered: ``b_t = ACTION_FILTER * b_{t-1} +
  (1 - ACTION_FILTER) * a_t`` with ``b = 0`` at reset, and the joint targets are
  ``clip(home + ACTION_SCALE * b_t, ctrlrange)``, offsets (in rad) around the ``home``
  keyframe's standing pose, clipped to each joint's ctrlrange. Control runs at 50 Hz
  (``FRAME_SKIP`` physics steps of 2 ms). The filter keeps an off-policy learner's exploration
  noise from toppling the robot in its first steps; an open-loop trot still walks through it.
  It also smooths the ``a1-joint`` noise, which is added to ``a`` before the filter.
* Observation (46 dims, `OBS_LAYOUT`): trunk height, gravity direction in the trunk frame,
  trunk linear and angular velocity in the trunk frame, the 12 joint positions and
  velocities, and the filtered action ``b_t``, the filter's state (with any joint noise), so
  the observation stays Markov. The height is there because termination depends on it.
* Reward: ``v_x + ALIVE_BONUS - CTRL_COST * |b_t|^2 - DRIFT_COST * v_y^2`` (`REWARD`), with
  ``v_x, v_y`` the trunk's world-frame velocity over the step (displacement / dt).
* Termination when the trunk falls: height below ``MIN_HEIGHT`` or tilt beyond
  ``MAX_TILT_DEG`` from upright. Episodes are cut at 1000 steps (TimeLimit, at registration).
* Reset: the ``home`` pose, joint positions and all velocities plus U[-RESET_NOISE, RESET_NOISE].
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
from gymnasium import spaces
from gymnasium.envs.mujoco import MujocoEnv

SCENE = Path(__file__).parent / "assets" / "unitree_a1" / "scene.xml"
FRAME_SKIP = 10
ACTION_SCALE = 0.5
ACTION_FILTER = 0.8
ALIVE_BONUS = 1.0
CTRL_COST = 0.05
DRIFT_COST = 1.0
MIN_HEIGHT = 0.15
MAX_TILT_DEG = 60.0
RESET_NOISE = 0.05
REWARD = (
    f"v_x + {ALIVE_BONUS:g} - {CTRL_COST:g}·|b|² - {DRIFT_COST:g}·v_y², b = {ACTION_FILTER:g}·b + {1 - ACTION_FILTER:.1f}·a "
    "(the low-pass filtered action); "
    f"ends if trunk z < {MIN_HEIGHT:g} m or tilt > {MAX_TILT_DEG:g}°"
)
OBS_LAYOUT = {  # name -> slice of the observation
    "height": slice(0, 1),
    "gravity": slice(1, 4),
    "linvel": slice(4, 7),
    "angvel": slice(7, 10),
    "qpos": slice(10, 22),
    "qvel": slice(22, 34),
    "filtered_action": slice(34, 46),
}


def compile_model() -> mujoco.MjModel:
    """The A1 scene without what needs the missing mesh and texture files."""
    spec = mujoco.MjSpec.from_file(str(SCENE))
    for geom in [g for g in spec.geoms if g.classname.name == "visual"]:
        spec.delete(geom)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    spec.delete(spec.texture("trunk_A1"))
    carbon = spec.material("carbonfibre")
    carbon.textures = [""] * len(carbon.textures)  # its one texture was trunk_A1
    return spec.compile()


class A1Env(MujocoEnv):
    """See the module docstring."""

    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 50}

    def __init__(self, **kwargs):
        obs_space = spaces.Box(-np.inf, np.inf, (OBS_LAYOUT["filtered_action"].stop,), np.float64)
        super().__init__(str(SCENE), FRAME_SKIP, obs_space, **kwargs)
        home = self.model.key("home")
        self.home_qpos, self.home_ctrl = home.qpos.copy(), home.ctrl.copy()
        self.filtered_action = np.zeros(self.model.nu)

    def _initialize_simulation(self):
        model = compile_model()
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    def _set_action_space(self):
        self.action_space = spaces.Box(-1.0, 1.0, (self.model.nu,), np.float32)
        return self.action_space

    def ctrl(self, action) -> np.ndarray:
        lo, hi = self.model.actuator_ctrlrange.T
        return np.clip(self.home_ctrl + ACTION_SCALE * action, lo, hi)

    def reward_terms(self, xy_before, filtered_action) -> dict:
        vx, vy = (self.data.qpos[:2] - xy_before) / self.dt
        return {
            "forward": vx,
            "alive": ALIVE_BONUS,
            "ctrl_cost": CTRL_COST * float(np.sum(np.square(filtered_action))),
            "drift_cost": DRIFT_COST * vy**2,
        }

    def fallen(self) -> bool:
        up_z = self.data.xmat[1][8]  # world z of the trunk's z axis: cos(tilt)
        return bool(self.data.qpos[2] < MIN_HEIGHT or up_z < np.cos(np.radians(MAX_TILT_DEG)))

    def step(self, action):
        action = np.asarray(action, np.float64)
        xy_before = self.data.qpos[:2].copy()
        self.filtered_action = ACTION_FILTER * self.filtered_action + (1 - ACTION_FILTER) * action
        self.do_simulation(self.ctrl(self.filtered_action), self.frame_skip)
        terms = self.reward_terms(xy_before, self.filtered_action)
        reward = terms["forward"] + terms["alive"] - terms["ctrl_cost"] - terms["drift_cost"]
        return self._get_obs(), reward, self.fallen(), False, terms

    def _get_obs(self) -> np.ndarray:
        rot = self.data.xmat[1].reshape(3, 3)  # trunk frame -> world
        qvel = self.data.qvel
        return np.concatenate([
            self.data.qpos[2:3],
            rot.T @ np.array([0.0, 0.0, -1.0]),
            rot.T @ qvel[:3],  # the free joint's linear velocity is in the world frame
            qvel[3:6],  # and its angular velocity in the body frame
            self.data.qpos[7:],
            qvel[6:],
            self.filtered_action,
        ])

    def reset_model(self):
        qpos, qvel = self.home_qpos.copy(), np.zeros(self.model.nv)
        qpos[7:] += self.np_random.uniform(-RESET_NOISE, RESET_NOISE, self.model.nu)
        qvel += self.np_random.uniform(-RESET_NOISE, RESET_NOISE, self.model.nv)
        self.set_state(qpos, qvel)
        self.data.ctrl[:] = self.home_ctrl
        self.filtered_action = np.zeros(self.model.nu)
        return self._get_obs()


def trot(t: float, a: float, b: float, f: float, sign: int) -> np.ndarray:
    """An open-loop trot's action at time `t`: diagonal leg pairs (FR+RL, FL+RR) in antiphase,
    thigh A·sin(2πft + φ), calf B·sin(2πft + φ + π/2) times `sign`, in action units. It shows
    the action space can walk without learning (`scripts/diagnostics/a1_trot.py`)."""
    action, ph = np.zeros(12), 2 * np.pi * f * t
    for leg, offset in enumerate([0.0, np.pi, np.pi, 0.0]):  # FR, FL, RR, RL (the actuator order)
        action[3 * leg + 1] = a * np.sin(ph + offset)
        action[3 * leg + 2] = b * sign * np.sin(ph + offset + np.pi / 2)
    return action


def episode(env, act, steps: int, seed: int) -> tuple[float, int, float]:
    """(forward speed in m/s, steps survived, return) of one episode of `act(obs, time)`."""
    u = env.unwrapped
    obs, _ = env.reset(seed=seed)
    x0, ret = u.data.qpos[0], 0.0
    for n in range(1, steps + 1):
        obs, r, terminated, truncated, _ = env.step(act(obs, u.data.time))
        ret += r
        if terminated or truncated:
            break
    return (u.data.qpos[0] - x0) / (n * u.dt), n, ret
