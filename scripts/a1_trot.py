"""Can bosa's `a1` action space walk? An open-loop trot, no learning.

Diagonal leg pairs (FR+RL, FL+RR) swing in antiphase: thigh action A·sin(2πft + φ), calf
action B·sin(2πft + φ + π/2), in the env's action units (0.5 rad each, before its low-pass
filter). Prints the five fastest of a small grid over (A, B, f, the calf's sign): forward
speed, steps survived of 250, return. With `--policy FILE.npz`, the forward speed of a zoo
snapshot over 3 deterministic episodes instead, to compare what SAC learned with what the
action space allows. With `--explore`, how many steps the A1 stays up under SAC's exploration
(uniform actions as in its start steps, Gaussian noise) at several settings of the env's
action filter (`bosa.a1.ACTION_FILTER`, 0 = none).

    python scripts/a1_trot.py
    python scripts/a1_trot.py --policy ~/.cache/bosa/zoo-runs/a1/snapshots/step0390000.npz
    python scripts/a1_trot.py --explore
"""

import argparse
import itertools

import jax
import numpy as np

from bosa import a1, envs
from bosa.zoo import collect, sac


def trot(t: float, a: float, b: float, f: float, sign: int) -> np.ndarray:
    action, ph = np.zeros(12), 2 * np.pi * f * t
    for leg, offset in enumerate([0.0, np.pi, np.pi, 0.0]):  # FR, FL, RR, RL (the actuator order)
        action[3 * leg + 1] = a * np.sin(ph + offset)
        action[3 * leg + 2] = b * sign * np.sin(ph + offset + np.pi / 2)
    return action


def episode(env, act, steps: int, seed: int) -> tuple[float, int, float]:
    """(forward speed in m/s, steps survived, return) of one episode."""
    u = env.unwrapped
    obs, _ = env.reset(seed=seed)
    x0, ret = u.data.qpos[0], 0.0
    for n in range(1, steps + 1):
        obs, r, terminated, truncated, _ = env.step(act(obs, u.data.time))
        ret += r
        if terminated or truncated:
            break
    return (u.data.qpos[0] - x0) / (n * u.dt), n, ret


def explore(env, episodes: int = 20):
    """Mean steps up (of 1000) and distance moved under SAC-like exploration noise, for several
    settings of the env's action filter."""
    noises = {
        "uniform": lambda rng: rng.uniform(-1, 1, 12),
        "gauss 0.3": lambda rng: np.clip(rng.normal(0, 0.3, 12), -1, 1),
        "gauss 0.5": lambda rng: np.clip(rng.normal(0, 0.5, 12), -1, 1),
    }
    default = a1.ACTION_FILTER  # the env reads it at every step
    try:
        for name, noise in noises.items():
            for beta in (0.0, 0.5, 0.7, 0.8, 0.9):
                a1.ACTION_FILTER, rng = beta, np.random.default_rng(0)
                runs = np.array([episode(env, lambda obs, t: noise(rng), 1000, ep) for ep in range(episodes)])
                steps, moved = runs[:, 1], np.abs(runs[:, 0]) * runs[:, 1] * env.unwrapped.dt
                print(f"{name:9s} filter {beta}: up {steps.mean():6.1f} steps (min {steps.min():.0f}), moved {moved.mean():.2f} m")
    finally:
        a1.ACTION_FILTER = default


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", help="a zoo snapshot (.npz) to measure instead of the trot")
    parser.add_argument("--variant", default="a1")
    parser.add_argument("--explore", action="store_true", help="steps survived under exploration noise, low-pass filtered or not")
    args = parser.parse_args()
    env = envs.make(args.variant)
    if args.explore:
        explore(env)
        return
    if args.policy:
        high = env.action_space.high.astype(np.float32)
        policy = collect.BatchedPolicy(sac.load_snapshot(args.policy), len(high), high, jax.random.PRNGKey(0), stochastic=False)
        runs = np.array([episode(env, lambda o, t: np.asarray(policy(o[None].astype(np.float32)))[0], 1000, 10_000 + k) for k in range(3)])
        print(f"{args.policy}: v_x {runs[:, 0].mean():.2f} m/s, {runs[:, 1].mean():.0f} steps, return {runs[:, 2].mean():.0f}")
        return
    grid = itertools.product([0.3, 0.6, 1.0], [0.3, 0.6, 1.0], [1.5, 2.5, 3.5], [1, -1])
    results = sorted(((*episode(env, lambda o, t, g=g: trot(t, *g), 250, 0), g) for g in grid), reverse=True)
    for v, n, ret, g in results[:5]:
        print(f"v_x {v:.2f} m/s, {n} of 250 steps, return {ret:.0f}; thigh {g[0]}, calf {g[1]}, {g[2]} Hz, calf sign {g[3]:+d}")


if __name__ == "__main__":
    main()
