"""Which parts of dataset collection change with the CPU's instruction set (docs/zoo.md).

Writes the walker2d medium policy's deterministic actions at the first 4096 states of
walker2d-medium and a walker2d-joint rollout under seeded random actions; with --against, prints
how far they are from another run's. Run it once plainly and again with a setting that hides a
CPU feature, e.g.

    python scripts/diagnostics/machine_sensitivity.py /tmp/plain.npz
    XLA_FLAGS=--xla_cpu_max_isa=AVX python scripts/diagnostics/machine_sensitivity.py /tmp/x.npz --against /tmp/plain.npz
    GLIBC_TUNABLES=glibc.cpu.hwcaps=-FMA python scripts/diagnostics/machine_sensitivity.py /tmp/g.npz --against /tmp/plain.npz

The first changes XLA's code for the policy, the second glibc's variants of the math functions
MuJoCo calls.
"""

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from bosa import envs
from bosa.data import load
from bosa.zoo import collect, provenance


def policy_actions(states: int) -> np.ndarray:
    params = collect.load_policy("walker2d", "medium.npz")
    policy = collect.BatchedPolicy(params, 6, np.ones(6, np.float32), jax.random.PRNGKey(0), stochastic=False)
    return np.asarray(policy(jnp.asarray(load("walker2d-medium").observations[:states])))


def rollout(steps: int) -> np.ndarray:
    """float64 observations of walker2d-joint episodes (seeds 0, 1, ...) under half-scale uniform actions."""
    env, rng, out, episode = envs.make("walker2d-joint"), np.random.default_rng(0), [], 0
    env.reset(seed=episode)
    while len(out) < steps:
        obs, _, term, trunc, _ = env.step(0.5 * rng.uniform(-1, 1, 6).astype(np.float32))
        out.append(obs)
        if term or trunc:
            episode += 1
            env.reset(seed=episode)
    return np.array(out)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("out")
    parser.add_argument("--against", help="an earlier run's output to compare with")
    parser.add_argument("--states", type=int, default=4096)
    parser.add_argument("--steps", type=int, default=1000)
    args = parser.parse_args()
    mine = {"actions": policy_actions(args.states), "rollout": rollout(args.steps)}
    np.savez(args.out, **mine)
    print("machine:", provenance.machine())
    if args.against:
        theirs = np.load(args.against)
        a, b = mine["actions"], theirs["actions"]
        print(f"policy actions: {(a != b).mean():.1%} of entries differ, by up to {np.abs(a - b).max():.2g}")
        moved = np.flatnonzero((mine["rollout"] != theirs["rollout"]).any(-1))
        first = f"from step {moved[0]} on" if len(moved) else "nowhere"
        print(f"MuJoCo rollout: differs {first}, by up to {np.abs(mine['rollout'] - theirs['rollout']).max():.2g}")


if __name__ == "__main__":
    main()
