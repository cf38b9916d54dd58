"""Soft Actor-Critic in JAX for the behavior-policy zoo (D4RL's recipe: SAC in each variant).

One file, top to bottom: networks, the pure jitted update (composed of `bosa.algos.sac_core`'s
sampling and losses), the device replay buffer, and the training loop. The loop alternates two
phases to amortize host overhead:

1. collect ``chunk`` env steps with the current policy (one jitted ``act`` call per step),
2. push them into the on-device replay buffer and run ``chunk`` updates in one ``lax.scan``
   (batch indices drawn with ``jax.random`` inside; metrics stacked out; no host syncs).

A run lives in ``$BOSA_DATA/zoo-runs/VARIANT/``: ``state.msgpack`` (params, optimizer states,
rng, env state), ``buffer-STEP.npz`` (the filled part of the replay buffer), ``snapshots/``
(actor params every ``snapshot_every`` steps with their 10-episode evaluation return),
``curve.json`` / ``curve.png`` and ``train.log``. ``resume=True`` continues after a kill and
reaches the same parameters as an uninterrupted run (env state, rng and buffer are restored).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from bosa import atomic, checkpoint, envs, plotting, runlock
from bosa.algos import sac_core
from bosa.errors import UserError
from bosa.evaluate import evaluate, normalized_score

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0  # CleanRL's bounds for the tanh-squashed log std


@dataclass(frozen=True)
class Config:
    hidden: int = 256
    lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    batch: int = 256
    start_steps: int = 5_000  # uniform random actions before the policy acts (as CleanRL/SB3)
    chunk: int = 1_000  # env steps collected, then updates run, per host round trip
    snapshot_every: int = 10_000  # actor snapshot + 10-episode evaluation
    checkpoint_every: int = 20_000  # full resumable checkpoint (multiple of snapshot_every)
    eval_episodes: int = 10
    seed: int = 0
    target_entropy: float | None = None  # the temperature's target; None: -dim(A), SAC's usual choice


def data_root() -> Path:
    return Path(os.environ.get("BOSA_DATA", Path.home() / ".cache" / "bosa")).expanduser()


def run_dir(variant: str) -> Path:
    return data_root() / "zoo-runs" / variant


# --------------------------------------------------------------------------- networks


class Actor(nn.Module):
    """Tanh-Gaussian policy: mean and log std heads on a 2-layer ReLU MLP, the log std squashed
    into its bounds by tanh (CleanRL). Its parameters are the layout of the shipped snapshots
    (`bosa/zoo/policies`), hence its own module beside `sac_core.TanhGaussian`."""

    act_dim: int
    hidden: int = 256

    @nn.compact
    def __call__(self, obs):
        x = nn.relu(nn.Dense(self.hidden)(obs))
        x = nn.relu(nn.Dense(self.hidden)(x))
        mean = nn.Dense(self.act_dim)(x)
        log_std = jnp.tanh(nn.Dense(self.act_dim)(x))
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1)
        return mean, log_std


class QNet(nn.Module):
    hidden: int = 256

    @nn.compact
    def __call__(self, obs, act):
        x = jnp.concatenate([obs, act], -1)
        x = nn.relu(nn.Dense(self.hidden)(x))
        x = nn.relu(nn.Dense(self.hidden)(x))
        return nn.Dense(1)(x)[..., 0]


# Twin critics as one vmapped module: both Q-nets run as batched matmuls, not a Python loop.
TwinQ = nn.vmap(
    QNet,
    variable_axes={"params": 0},
    split_rngs={"params": True},
    in_axes=None,
    out_axes=0,
    axis_size=2,
)


def sample_action(actor: Actor, params, obs, key):
    """Reparameterized tanh-Gaussian sample in [-1, 1] and its log-probability."""
    return sac_core.sample(*actor.apply(params, obs), key)


def deterministic_action(actor: Actor, params, obs):
    return jnp.tanh(actor.apply(params, obs)[0])


# --------------------------------------------------------------------------- state and update


class SACState(NamedTuple):
    actor: dict
    critic: dict
    target: dict
    log_alpha: jax.Array
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    alpha_opt: optax.OptState
    key: jax.Array
    step: jax.Array  # updates done


class Buffer(NamedTuple):
    """Fixed-capacity replay arrays on the device; ``size`` rows are filled (no wrap-around)."""

    obs: jax.Array
    act: jax.Array
    rew: jax.Array
    next_obs: jax.Array
    terminal: jax.Array
    timeout: jax.Array
    size: jax.Array


def batch_rows(buffer: Buffer, idx) -> dict:
    """Rows `idx` of the buffer under the engine's column names, terminals as float32."""
    return {
        "observations": buffer.obs[idx],
        "actions": buffer.act[idx],
        "rewards": buffer.rew[idx],
        "next_observations": buffer.next_obs[idx],
        "terminals": buffer.terminal[idx].astype(jnp.float32),
    }


class SAC:
    """Networks, optimizers and the pure functions of one SAC learner (a `sac_core` learner)."""

    def __init__(self, obs_dim: int, act_dim: int, config: Config = Config()):
        self.obs_dim, self.act_dim, self.config = obs_dim, act_dim, config
        self.actor = Actor(act_dim, config.hidden)
        self.critic = TwinQ(config.hidden)
        self.opt = optax.adam(config.lr)
        self.target_entropy = sac_core.target_entropy(float(act_dim), config.target_entropy)

    def init(self, key) -> SACState:
        ka, kc, key = jax.random.split(key, 3)
        obs, act = jnp.zeros((1, self.obs_dim)), jnp.zeros((1, self.act_dim))
        actor = self.actor.init(ka, obs)
        critic = self.critic.init(kc, obs, act)
        log_alpha = jnp.zeros(())
        target = jax.tree.map(jnp.copy, critic)  # a distinct buffer: the update donates both
        return SACState(
            actor, critic, target, log_alpha,
            self.opt.init(actor), self.opt.init(critic), self.opt.init(log_alpha),
            key, jnp.zeros((), jnp.int32),
        )  # fmt: skip

    def empty_buffer(self, capacity: int) -> Buffer:
        f = lambda *shape: jnp.zeros((capacity, *shape), jnp.float32)
        b = lambda: jnp.zeros((capacity,), bool)
        return Buffer(f(self.obs_dim), f(self.act_dim), f(), f(self.obs_dim), b(), b(), jnp.zeros((), jnp.int32))

    def sample(self, params, obs, key):
        return sample_action(self.actor, params, obs, key)

    def q(self, params, obs, act):
        return self.critic.apply(params, obs, act)

    def update(self, state: SACState, batch: dict, key) -> tuple[SACState, dict]:
        """One SAC step on `batch` (engine column names, `batch_rows`): twin-critic TD, actor,
        temperature, target EMA. Pure."""
        cfg = self.config
        k_next, k_pi = jax.random.split(key)
        alpha = jnp.exp(state.log_alpha)
        td_target = sac_core.soft_target(self, state.actor, state.target, batch, k_next, alpha, cfg.gamma)

        def critic_loss(params):
            td, q = sac_core.td_loss(self, params, batch, td_target)
            return td.sum(), q.mean()

        (c_loss, q_mean), c_grad = jax.value_and_grad(critic_loss, has_aux=True)(state.critic)
        c_upd, critic_opt = self.opt.update(c_grad, state.critic_opt)
        critic = optax.apply_updates(state.critic, c_upd)

        actor_loss = lambda params: sac_core.actor_loss(self, params, critic, batch["observations"], k_pi, alpha)
        (a_loss, logp), a_grad = jax.value_and_grad(actor_loss, has_aux=True)(state.actor)
        a_upd, actor_opt = self.opt.update(a_grad, state.actor_opt)
        actor = optax.apply_updates(state.actor, a_upd)

        al_grad = jax.grad(sac_core.temperature_loss)(state.log_alpha, logp, self.target_entropy)
        al_upd, alpha_opt = self.opt.update(al_grad, state.alpha_opt)
        log_alpha = optax.apply_updates(state.log_alpha, al_upd)

        target = optax.incremental_update(critic, state.target, cfg.tau)
        new = SACState(actor, critic, target, log_alpha, actor_opt, critic_opt, alpha_opt, state.key, state.step + 1)
        metrics = {
            "critic_loss": c_loss,
            "actor_loss": a_loss,
            "alpha": alpha,
            "entropy": -logp.mean(),
            "q": q_mean,
        }
        return new, metrics

    def update_many(self, state: SACState, buffer: Buffer, n: int) -> tuple[SACState, dict]:
        """`n` updates in one `lax.scan`, uniform minibatches from the filled buffer."""

        def body(state, _):
            key, k_idx, k_upd = jax.random.split(state.key, 3)
            idx = jax.random.randint(k_idx, (self.config.batch,), 0, buffer.size)
            state, metrics = self.update(state._replace(key=key), batch_rows(buffer, idx), k_upd)
            return state, metrics

        return jax.lax.scan(body, state, None, length=n)

    @staticmethod
    def push(buffer: Buffer, chunk: dict) -> Buffer:
        """Append a chunk of transitions at row ``size`` (capacity is a multiple of the chunk)."""
        at = buffer.size
        put = lambda arr, x: jax.lax.dynamic_update_slice_in_dim(arr, x.astype(arr.dtype), at, 0)
        return Buffer(
            put(buffer.obs, chunk["obs"]),
            put(buffer.act, chunk["act"]),
            put(buffer.rew, chunk["rew"]),
            put(buffer.next_obs, chunk["next_obs"]),
            put(buffer.terminal, chunk["terminal"]),
            put(buffer.timeout, chunk["timeout"]),
            at + chunk["rew"].shape[0],
        )

    def act(self, params, obs, key, step):
        """Stochastic action for one observation; the key is folded with the env step."""
        a, _ = sample_action(self.actor, params, obs[None], jax.random.fold_in(key, step))
        return a[0]

    def act_deterministic(self, params, obs):
        return deterministic_action(self.actor, params, obs)


# --------------------------------------------------------------------------- env state (for exact resume)


def env_state(env, obs, ep_return, ep_len) -> dict:
    """Everything needed to continue an episode bit-for-bit after a restart, JSON-able."""
    u = env.unwrapped
    st = {
        "qpos": u.data.qpos.tolist(),
        "qvel": u.data.qvel.tolist(),
        "qacc_warmstart": u.data.qacc_warmstart.tolist(),
        "time": float(u.data.time),
        "np_random": u.np_random.bit_generator.state,
        "elapsed": _time_limit(env)._elapsed_steps,
        "obs": np.asarray(obs).tolist(),
        "ep_return": ep_return,
        "ep_len": ep_len,
    }
    if isinstance(env, envs.JointNoiseWrapper):
        st["noise_rng"] = env.rng.bit_generator.state
    return st


def restore_env_state(env, st: dict):
    env.reset(seed=0)  # sets up wrappers (order enforcing etc.); everything is overwritten below
    u = env.unwrapped
    u.set_state(np.array(st["qpos"]), np.array(st["qvel"]))
    u.data.qacc_warmstart[:] = st["qacc_warmstart"]
    u.data.time = st["time"]
    u.np_random.bit_generator.state = st["np_random"]
    _time_limit(env)._elapsed_steps = st["elapsed"]
    if "noise_rng" in st:
        env.rng.bit_generator.state = st["noise_rng"]
    return np.array(st["obs"], np.float32), st["ep_return"], st["ep_len"]


def _time_limit(env):
    import gymnasium as gym

    e = env
    while not isinstance(e, gym.wrappers.TimeLimit):
        e = e.env
    return e


# --------------------------------------------------------------------------- snapshots


def flatten_params(params) -> dict[str, np.ndarray]:
    """{'params/Dense_0/kernel': array, ...}: a flat, pickle-free layout for npz files."""
    flat = jax.tree_util.tree_flatten_with_path(params)[0]
    return {"/".join(str(getattr(k, "key", k)) for k in path): np.asarray(v) for path, v in flat}


def unflatten_params(flat: dict[str, np.ndarray]) -> dict:
    tree: dict = {}
    for name, value in flat.items():
        node = tree
        *parents, leaf = name.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = jnp.asarray(value, jnp.float32)
    return tree


def save_snapshot(path: Path, actor_params, **meta):
    arrays = flatten_params(actor_params)
    _atomic_npz(path, arrays)
    atomic.write_json(path.with_suffix(".json"), meta)


def _atomic_npz(path: Path, arrays: dict):
    with atomic.replacing(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)


def load_curve(out: Path) -> list[dict]:
    path = out / "curve.json"
    return json.loads(path.read_text()) if path.exists() else []


def plot_curve(out: Path, variant: str, curve: list[dict]):
    steps = np.array([c["step"] for c in curve])
    mean = np.array([c["return_mean"] for c in curve])
    std = np.array([c["return_std"] for c in curve])
    fig, ax = plotting.axes((6, 4))
    ax.plot(steps, mean, label="eval return (10 episodes, deterministic)")
    ax.fill_between(steps, mean - std, mean + std, alpha=0.25)
    ax.set_xlabel("env steps")
    ax.set_ylabel("return")
    ax.set_title(f"SAC in {variant}")
    ax.legend(loc="lower right")
    plotting.save(fig, out / "curve.png", dpi=100)


# --------------------------------------------------------------------------- training loop


def train(
    variant: str,
    steps: int = 1_000_000,
    config: Config = Config(),
    out: str | os.PathLike | None = None,
    resume: bool = False,
    progress: bool = True,
    log=print,
) -> dict:
    """Train SAC in `variant` for `steps` env steps (= updates); returns the run summary."""
    cfg = config
    if cfg.checkpoint_every % cfg.snapshot_every or cfg.snapshot_every % cfg.chunk:
        raise UserError("checkpoint_every must be a multiple of snapshot_every, and that of chunk")
    steps = -(-steps // cfg.chunk) * cfg.chunk
    out = Path(out) if out is not None else run_dir(variant)
    with runlock.hold(out):  # two trainers writing one run would corrupt it
        return _train(variant, steps, cfg, out, resume, progress, log)


def _train(variant: str, steps: int, cfg: Config, out: Path, resume: bool, progress: bool, log) -> dict:
    """`train`'s body, run while this process holds the run folder's lock."""
    env = envs.make(variant)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    scale = np.asarray(env.action_space.high, np.float32)
    sac, fns = _compiled(obs_dim, act_dim, cfg)

    state = fns["init"](jax.random.PRNGKey(cfg.seed))
    act_key = jax.random.PRNGKey(cfg.seed + 1)
    buffer = fns["empty_buffer"](steps)
    rng = np.random.default_rng([cfg.seed, 0xB05A])
    done_steps = 0
    state_path = out / "state.msgpack"
    if resume and state_path.exists():
        state, meta = checkpoint.load(state_path, state)
        written = {**dataclasses.asdict(Config()), **meta["config"]}  # a field the run lacks had its default
        if meta["variant"] != variant or written != dataclasses.asdict(cfg):
            raise UserError(f"{state_path} was written for another variant or config; use another --out")
        done_steps = meta["env_steps"]
        steps = max(steps, -(-meta["steps"] // cfg.chunk) * cfg.chunk)
        buffer = fns["empty_buffer"](steps)
        with np.load(out / f"buffer-{done_steps}.npz") as z:
            buffer = fns["push"](buffer, {k: z[k] for k in z.files})
        rng.bit_generator.state = meta["host_rng"]
        obs, ep_return, ep_len = restore_env_state(env, meta["env"])
        log(f"resumed {variant} at step {done_steps} from {out}")
    elif state_path.exists() and not resume:
        raise UserError(f"{out} already holds a run; pass --resume to continue it or remove the folder")
    else:
        out.mkdir(parents=True, exist_ok=True)
        obs, _ = env.reset(seed=cfg.seed)
        ep_return, ep_len = 0.0, 0
    curve = [c for c in load_curve(out) if c["step"] <= done_steps]

    act, act_det, push, update_many = fns["act"], fns["act_det"], fns["push"], fns["update_many"]
    episodes: list[tuple[int, float, int]] = []

    def evaluate_snapshot(step):
        res = evaluate(lambda o: scale * np.asarray(act_det(state.actor, o)), variant, cfg.eval_episodes, seed=0)
        s = res.summary()
        entry = {"step": step, **s, "train_episode_return": episodes[-1][1] if episodes else None}
        save_snapshot(out / "snapshots" / f"step{step:07d}.npz", state.actor, variant=variant, **entry)
        return entry

    if not curve:
        curve.append(evaluate_snapshot(0))

    from bosa.progress import Progress

    t0, n0 = time.time(), done_steps
    with Progress(progress) as bar:
        bar.phase(variant, steps, done_steps)
        ret = curve[-1]["return_mean"]
        while done_steps < steps:
            chunk = {k: [] for k in ("obs", "act", "rew", "next_obs", "terminal", "timeout")}
            for _ in range(cfg.chunk):
                if done_steps < cfg.start_steps:
                    a = rng.uniform(-1, 1, act_dim).astype(np.float32)
                else:
                    a = np.asarray(act(state.actor, obs, act_key, done_steps))
                next_obs, r, terminated, truncated, _ = env.step(scale * a)
                for k, v in zip(chunk, (obs, a, r, next_obs, terminated, truncated)):
                    chunk[k].append(v)
                ep_return += float(r)
                ep_len += 1
                done_steps += 1
                obs = next_obs
                if terminated or truncated:
                    episodes.append((done_steps, ep_return, ep_len))
                    obs, _ = env.reset()
                    ep_return, ep_len = 0.0, 0
            buffer = push(buffer, {k: np.asarray(v) for k, v in chunk.items()})
            state, metrics = update_many(state, buffer, cfg.chunk)
            if not np.isfinite(float(metrics["critic_loss"][-1])):
                raise UserError(f"NaN/inf critic loss in {variant} at step {done_steps}; the last good checkpoint is kept")

            if done_steps % cfg.snapshot_every == 0:
                entry = evaluate_snapshot(done_steps)
                entry["metrics"] = {k: float(np.mean(v)) for k, v in metrics.items()}
                entry["steps_per_s"] = (done_steps - n0) / (time.time() - t0)
                curve.append(entry)
                atomic.write_json(out / "curve.json", curve)
                plot_curve(out, variant, curve)
                log(
                    f"{variant} step {done_steps}: eval {entry['return_mean']:.1f} ± {entry['return_std']:.1f} "
                    f"alpha {entry['metrics']['alpha']:.3f} q {entry['metrics']['q']:.1f} "
                    f"{entry['steps_per_s']:.1f} steps/s"
                )
                ret = entry["return_mean"]
            if done_steps % cfg.checkpoint_every == 0 or done_steps == steps:
                _checkpoint(out, state, buffer, done_steps, steps, variant, cfg, rng, env, obs, ep_return, ep_len)
            bar.advance(done_steps, f"eval return {ret:.1f}")
    env.close()
    summary = {"variant": variant, "steps": done_steps, "final_return": curve[-1]["return_mean"], "out": str(out)}
    atomic.write_json(out / "summary.json", summary)
    return summary


@functools.lru_cache(maxsize=8)
def _compiled(obs_dim: int, act_dim: int, cfg: Config):
    """Jitted functions per (dims, config): runs in one process (tests, sweeps) share compiles."""
    sac = SAC(obs_dim, act_dim, cfg)
    return sac, {
        "init": jax.jit(sac.init),
        "empty_buffer": jax.jit(sac.empty_buffer, static_argnums=0),
        "act": jax.jit(sac.act),
        "act_det": jax.jit(sac.act_deterministic),
        "push": jax.jit(SAC.push, donate_argnums=0),
        "update_many": jax.jit(sac.update_many, static_argnums=2, donate_argnums=0),
    }


def _checkpoint(out, state, buffer, done_steps, steps, variant, cfg, rng, env, obs, ep_return, ep_len):
    """Buffer first (named by step), then the state pointing at it, then drop older buffers."""
    n = int(buffer.size)
    arrays = {k: np.asarray(getattr(buffer, k)[:n]) for k in ("obs", "act", "rew", "next_obs", "terminal", "timeout")}
    _atomic_npz(out / f"buffer-{done_steps}.npz", arrays)
    meta = {
        "variant": variant,
        "env_steps": done_steps,
        "steps": steps,
        "config": dataclasses.asdict(cfg),
        "host_rng": rng.bit_generator.state,
        "env": env_state(env, obs, ep_return, ep_len),
    }
    checkpoint.save(out / "state.msgpack", state, **meta)
    for old in out.glob("buffer-*.npz"):
        if old.name != f"buffer-{done_steps}.npz":
            old.unlink()


def load_snapshot(path: str | os.PathLike) -> dict:
    """Actor params of a snapshot npz (any float dtype; computed in float32)."""
    with np.load(path) as z:
        return unflatten_params({k: z[k] for k in z.files})


def normalized(variant: str, ret: float) -> float:
    return float(normalized_score(variant, ret))
