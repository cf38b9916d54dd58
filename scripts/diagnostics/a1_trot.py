"""Can bosa's `a1` action space walk? An open-loop trot (`bosa.a1.trot`), no learning.

Diagonal leg pairs (FR+RL, FL+RR) swing in antiphase: thigh action A·sin(2πft + φ), calf
action B·sin(2πft + φ + π/2), in the env's action units (0.5 rad each, before its low-pass
filter). Prints the five fastest of a small grid over (A, B, f, the calf's sign): forward
speed, steps survived of 250, return. With `--policy FILE.npz`, the forward speed of a zoo
snapshot over 3 deterministic episodes instead, to compare what SAC learned with what the
action space allows. With `--explore`, how many steps the A1 stays up under SAC's exploration
(uniform actions as in its start steps, Gaussian noise) at several settings of the env's
action filter (`bosa.a1.ACTION_FILTER`, 0 = none).

    python scripts/diagnostics/a1_trot.py
    python scripts/diagnostics/a1_trot.py --policy ~/.cache/bosa/zoo-runs/a1/snapshots/step0390000.npz
    python scripts/diagnostics/a1_trot.py --explore
"""

import argparse
import itertools

import jax
import numpy as np

from bosa import a1, envs
from bosa.zoo import collect, sac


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
                runs = np.array([a1.episode(env, lambda obs, t: noise(rng), 1000, ep) for ep in range(episodes)])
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
        runs = np.array([a1.episode(env, lambda o, t: np.asarray(policy(o[None].astype(np.float32)))[0], 1000, 10_000 + k) for k in range(3)])
        print(f"{args.policy}: v_x {runs[:, 0].mean():.2f} m/s, {runs[:, 1].mean():.0f} steps, return {runs[:, 2].mean():.0f}")
        return
    grid = itertools.product([0.3, 0.6, 1.0], [0.3, 0.6, 1.0], [1.5, 2.5, 3.5], [1, -1])
    results = sorted(((*a1.episode(env, lambda o, t, g=g: a1.trot(t, *g), 250, 0), g) for g in grid), reverse=True)
    for v, n, ret, g in results[:5]:
        print(f"v_x {v:.2f} m/s, {n} of 250 steps, return {ret:.0f}; thigh {g[0]}, calf {g[1]}, {g[2]} Hz, calf sign {g[3]:+d}")


if __name__ == "__main__":
    main()
