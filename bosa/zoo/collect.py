"""Shipped behavior policies and D4RL-style datasets materialized from them on demand.

Export (`export`): from a finished SAC run, pick D4RL's snapshots and write them as float16
npz files (no pickle) under ``bosa/zoo/policies/VARIANT/`` with a ``manifest.json``
holding the sha256 of every file; a file whose hash does not match is refused.

* ``expert``: among the 5 snapshots with the highest training-time (deterministic) evaluation
  return, the one with the highest sampled-action return: datasets are collected with sampled
  actions, and a snapshot's deterministic and sampled returns can differ by a third.
* ``medium`` (`MEDIUM_RULE`), matched to D4RL's own medium dataset (`bosa.zoo.reference`): in a
  base env whose D4RL medium episodes end before the time limit (hopper, walker2d), the snapshot
  whose sampled-action episodes have D4RL's mean length (its episode count at 10⁶ rows); where
  every episode lasts 1000 steps (halfcheetah) the length says nothing, and medium is D4RL's own
  rule, the first snapshot at a third of the expert's return, and so it is for the A1, which D4RL
  lacks (its datasets hold the paper's 3·10⁴ target rows by default). A shifted variant has no D4RL
  counterpart: its medium sits at the same fraction of its own expert's sampled return as its
  base env's medium does.
* ``replay-XX``: up to K snapshots that regenerate a medium-replay-like buffer. The true buffer
  holds ``start_steps`` uniform-random transitions, then transitions from every policy iterate
  up to its end (`REPLAY_RULE`: D4RL's is the medium snapshot; bosa's SAC reaches medium later
  than D4RL's did, so a base env's buffer ends where it holds D4RL's episode count, and a shifted
  variant's at the base env's return fraction). We split ``[start_steps, end)`` into K equal intervals;
  each interval's share of transitions is collected (sampled actions) by one snapshot: among
  the snapshots within one snapshot period of the interval, the one whose sampled-action return
  (10 episodes) is closest to the mean return of the true buffer's episodes in that interval
  (single snapshots are noisy: hopper's snapshot at 20k steps falls at once while the
  policies around it did not). Without the run's buffer, the snapshot nearest the midpoint.
  How close the result is to the real buffer is measured at export (episode returns, reward
  per step, state statistics) and stored in the manifest as ``replay.closeness``.

Datasets (`build`, `make`, `load_named`): ``VARIANT-QUALITY`` with quality in `QUALITIES`, or
``VARIANT-QUALITY@BEHAVIOR``: collected in VARIANT by the shipped policies of zoo variant
BEHAVIOR (e.g. ``hopper-friction=2-medium@hopper``, hopper's own medium policy in a shifted env),
a source whose behavior is the target's and whose dynamics alone differ; it costs rollouts only.
A dataset of a shifted env carries on its card the oracle's mismatch to its base env's dynamics
(`bosa.data.oracle`).
Actions are sampled from the tanh-Gaussian policy (as SAC collected its data); `random` is
uniform in the action box. Many envs run at once with one batched policy call per step;
episodes are appended in completion order, and the last one is cut to the requested size and
marked as a timeout. Same name, size and seed give identical arrays. Results are cached as
``$BOSA_DATA/datasets/NAME/size{N}-seed{S}.npz`` beside a dataset card ``.json``.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import bosa
from bosa import atomic, checkpoint, envs, files
from bosa.algos.bosa import Config as BOSA  # its filter's tolerance on a dataset's card
from bosa.data import oracle
from bosa.data.dataset import FIELDS, Dataset
from bosa.errors import UserError
from bosa.evaluate import evaluate, normalized_score
from bosa.zoo import provenance, reference, sac
from bosa.zoo.vecenv import VecEnv

QUALITIES = ("medium-replay", "medium-expert", "random", "medium", "expert")  # longest suffix first
ZOO_VARIANTS = [b + s for b in ("hopper", "walker2d", "halfcheetah") for s in ("", "-mass", "-joint")] + ["a1", "a1-joint"]
D4RL_SIZE = 1_000_000
A1_TARGET_SIZE = 30_000  # the paper's quadruped target set: 3·10⁴ transitions (its source: 2·10⁶, D4RL's medium-expert)
MEDIUM_RULE = (
    "expert = among the 5 snapshots with the highest training-time evaluation return (mean of 10 "
    "deterministic episodes), the one with the highest sampled-action return (10 episodes, the "
    "behavior that generates the data); medium = among the snapshots before the expert whose "
    "training-time return is >= 1/6 of the expert's: in a base env whose D4RL medium dataset has "
    "episodes shorter than the time limit, the one whose sampled-action episodes (20) have the mean "
    "length closest to D4RL's; in a base env whose episodes all reach the limit, the first snapshot "
    "whose training-time return is >= 1/3 of the expert's; in a shifted variant, the one whose "
    "sampled-action return as a fraction of its expert's is closest to its base env's medium's"
)
REPLAY_RULE = (
    "medium-replay = the SAC run's replay buffer up to a snapshot step no later than the expert's: in "
    "a base env with D4RL's episode count, the step whose buffer holds the count closest to D4RL's; "
    "in a shifted variant, the step whose buffer episodes' mean return, as a fraction of its "
    "expert's sampled return, is closest to its base env's; without the buffer or a reference, the "
    "medium step (D4RL's own definition)"
)
MEDIUM_EPISODES = 20  # sampled-action episodes per candidate snapshot when matching the medium
MAX_EPISODE_STEPS = 1000


def policies_dir() -> Path:
    """Shipped policies (package data); ``$BOSA_ZOO_POLICIES`` points elsewhere (tests, new zoos)."""
    return Path(os.environ.get("BOSA_ZOO_POLICIES", Path(__file__).parent / "policies"))


def datasets_dir() -> Path:
    return sac.data_root() / "datasets"


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# --------------------------------------------------------------------------- names


def parse_name(name: str) -> tuple[str, str]:
    """``'hopper-mass-medium-replay'`` -> (``'hopper-mass'``, ``'medium-replay'``), the env the rows
    come from and the quality; a ``@BEHAVIOR`` suffix (`behavior_of`) is checked and dropped."""
    body, at, behavior = name.partition("@")
    for q in QUALITIES:
        if body.endswith("-" + q):
            variant = body[: -len(q) - 1]
            base = envs.parse_variant(variant)[0]
            if at and envs.parse_variant(behavior)[0] != base:
                raise UserError(f"dataset name '{name}': the behavior '{behavior}' acts in another env than '{variant}'")
            return variant, q
    raise UserError(f"dataset name '{name}' must be VARIANT-QUALITY[@BEHAVIOR] with quality one of {', '.join(QUALITIES)}")


def behavior_of(name: str) -> str:
    """The zoo variant whose shipped policies collect dataset `name`: the one after ``@``, else its own."""
    variant, _ = parse_name(name)
    return name.partition("@")[2] or variant


def name_tag(name: str) -> str:
    """`policy_tag` of the policies that collect dataset `name`."""
    return policy_tag(behavior_of(name), parse_name(name)[1])


def manifest(variant: str, root: Path | None = None) -> dict | None:
    path = (root or policies_dir()) / variant / "manifest.json"
    return json.loads(path.read_text()) if path.exists() else None


def policy_tag(variant: str, quality: str) -> str:
    """Cache-file suffix naming the shipped policies a dataset comes from (a hash of their
    manifest), so that re-exporting a variant never serves datasets of its old policies."""
    if quality == "random":
        return ""
    path = policies_dir() / variant / "manifest.json"
    return "-policies" + hashlib.sha256(path.read_bytes()).hexdigest()[:10] if path.exists() else ""


def cache_path(name: str, size: int, seed: int) -> Path:
    tag = name_tag(name)
    return datasets_dir() / name / f"size{size}-seed{seed}{tag}.npz"


def default_size(variant: str, quality: str, behavior: str | None = None) -> int:
    """D4RL's sizes; medium-replay holds the true buffer of the `behavior`'s run (default: the variant's)."""
    if variant == "a1" and quality != "medium-replay":
        return A1_TARGET_SIZE
    if quality == "medium-expert":
        return 2 * D4RL_SIZE
    if quality == "medium-replay":
        return _require_manifest(behavior or variant)["replay"]["size"]  # the true buffer's size, as in D4RL
    return D4RL_SIZE


def size_of(name: str) -> int:
    """The default size of dataset `name`."""
    return default_size(*parse_name(name), behavior_of(name))


def list_names() -> list[dict]:
    """Every zoo name, whether its policies are shipped, and the cached (size, seed) pairs."""
    rows = []
    for variant in ZOO_VARIANTS:
        has_policies = manifest(variant) is not None
        for q in ("random", "medium", "medium-replay", "expert", "medium-expert"):
            name = f"{variant}-{q}"
            ok = q == "random" or has_policies
            tag = policy_tag(variant, q)
            files = (datasets_dir() / name).glob(f"size*-seed*{tag}.npz")
            cached = sorted(p.stem.removesuffix(tag) for p in files if tag or "-policies" not in p.stem)
            rows.append({"name": name, "available": "yes" if ok else "no (zoo not trained)", "cached": ", ".join(cached) or "-"})
    return rows


# --------------------------------------------------------------------------- policies


def _require_manifest(variant: str) -> dict:
    m = manifest(variant)
    if m is None:
        raise UserError(
            f"no behavior policies for '{variant}' in {policies_dir()}: of its datasets only {variant}-random "
            f"exists. The zoo's datasets: {available()}. To add {variant}'s: `bosa zoo train {variant}`, "
            f"then `bosa zoo export {variant}`"
        )
    return m


def available() -> str:
    """The datasets `list_names` offers, in one line: {variants}-{qualities}."""
    names = [r["name"] for r in list_names() if r["available"] == "yes"]
    variants = dict.fromkeys(parse_name(n)[0] for n in names if not n.endswith("-random"))
    qualities = dict.fromkeys(parse_name(n)[1] for n in names if parse_name(n)[0] in variants)
    return f"{{{','.join(variants)}}}-{{{','.join(qualities)}}}"


def load_policy(variant: str, file: str) -> dict:
    """Actor params of a shipped policy file, refused unless its sha256 matches the manifest."""
    m = _require_manifest(variant)
    path = policies_dir() / variant / file
    expected = m["files"].get(file)
    if expected is None:
        raise UserError(f"{path}: not listed in {variant}/manifest.json")
    if not path.exists():
        raise UserError(f"{path}: missing policy file")
    got = sha256(path)
    if got != expected:
        raise UserError(
            f"{path}: sha256 {got[:16]}… does not match the manifest's {expected[:16]}…; the file is "
            "corrupted or was edited: restore it (git checkout) or re-export the zoo"
        )
    return sac.load_snapshot(path)


class BatchedPolicy:
    """One jitted call per step for all envs: sampled (or deterministic) tanh-Gaussian actions."""

    def __init__(self, params, act_dim: int, scale: np.ndarray, seed_key, stochastic: bool = True):
        self.params, self.scale, self.key, self.t = params, scale, seed_key, 0
        actor = sac.Actor(act_dim, params["params"]["Dense_0"]["kernel"].shape[1])
        if stochastic:
            self._fn = jax.jit(lambda p, o, k, t: sac.sample_action(actor, p, o, jax.random.fold_in(k, t))[0])
        else:
            self._fn = jax.jit(lambda p, o, k, t: sac.deterministic_action(actor, p, o))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        a = self._fn(self.params, jnp.asarray(obs, jnp.float32), self.key, self.t)
        self.t += 1
        return self.scale * np.asarray(a)


def evaluate_params(variant: str, params, episodes: int = 10, seed: int = 1, stochastic: bool = False) -> dict:
    env = envs.make(variant)
    act_dim, scale = env.action_space.shape[0], np.asarray(env.action_space.high, np.float32)
    env.close()
    policy = BatchedPolicy(params, act_dim, scale, jax.random.PRNGKey(seed), stochastic)
    res = evaluate(policy, variant, episodes, seed=seed)
    return {**res.summary(), "episodes": episodes, "eval_seed": seed, "stochastic": stochastic}


# --------------------------------------------------------------------------- collection


def default_workers(size: int) -> int:
    """Env-stepping processes: ``$BOSA_COLLECT_WORKERS``, else one per core (at most 8) for big
    collections on machines with 4+ cores. On 2 cores the pipe traffic costs more than it gains."""
    if "BOSA_COLLECT_WORKERS" in os.environ:
        return int(os.environ["BOSA_COLLECT_WORKERS"])
    cores = len(os.sched_getaffinity(0))
    return min(cores, 8) if size >= 100_000 and cores >= 4 else 1


def collect(
    variant: str, params, size: int, seed: int, segment: int = 0, n_envs: int | None = None, workers: int | None = None, progress=None
) -> dict:
    """`size` transitions from `params` (None: uniform random actions), whole episodes but the last,
    and the returns of those episodes (the last one's up to the cut); `progress(transitions,
    episodes)` hears of every finished episode.

    Env i of segment j is reset with a seed from SeedSequence([seed, j, i]) (never the evaluation
    seeds), actions are sampled with a JAX key from the same sequence, so the arrays depend only on
    (variant, params, size, seed, segment), not on the number of worker processes.
    """
    n_envs = n_envs or int(np.clip(size // 2000, 1, 128))
    ss = np.random.SeedSequence([seed, segment, 0xC011EC7])
    vec = VecEnv(variant, ss.generate_state(n_envs, np.uint32), workers or default_workers(size))
    obs_dim, act_dim, scale = vec.obs_dim, vec.act_dim, vec.scale
    if params is None:
        rng = np.random.default_rng(ss.spawn(1)[0])
        policy = lambda o: scale * rng.uniform(-1, 1, (len(o), act_dim)).astype(np.float32)
    else:
        key = jax.random.PRNGKey(int(ss.generate_state(1, np.uint32)[0]))
        policy = BatchedPolicy(params, act_dim, scale, key, stochastic=True)

    T = MAX_EPISODE_STEPS  # every env has Gymnasium's 1000-step time limit
    ep = {
        "observations": np.zeros((n_envs, T, obs_dim), np.float32),
        "actions": np.zeros((n_envs, T, act_dim), np.float32),
        "rewards": np.zeros((n_envs, T), np.float32),
        "next_observations": np.zeros((n_envs, T, obs_dim), np.float32),
        "terminals": np.zeros((n_envs, T), bool),
        "timeouts": np.zeros((n_envs, T), bool),
    }
    rows = np.arange(n_envs)
    length = np.zeros(n_envs, np.int64)
    obs = vec.first_obs
    done_parts: list[dict] = []
    total = 0
    try:
        while total < size:
            actions = np.asarray(policy(obs), np.float32)
            nxt, rew, term, trunc, after = vec.step(actions)
            for key_, value in zip(FIELDS, (obs, actions, rew, nxt, term, trunc)):
                ep[key_][rows, length] = value
            length += 1
            for i in np.flatnonzero(term | trunc):
                t = length[i]
                done_parts.append({k: v[i, :t].copy() for k, v in ep.items()})
                total += t
                length[i] = 0
                if progress is not None:
                    progress(min(total, size), len(done_parts))
            obs = after
    finally:
        vec.close()
    arrays = {k: np.concatenate([p[k] for p in done_parts])[:size] for k in FIELDS}
    if not arrays["terminals"][-1]:
        arrays["timeouts"][-1] = True  # the cut ends a trajectory: a boundary, like D4RL's files
    # from the kept rows: envs that end an episode in the step that crosses `size` overshoot it
    return {"arrays": arrays, "episode_returns": Dataset(**arrays).episode_returns().tolist()}


def _returns_summary(returns) -> dict:
    r = np.asarray(returns, np.float64)
    return {"episodes": len(r), "mean": float(r.mean()), "std": float(r.std()), "min": float(r.min()), "max": float(r.max())}


def _policy_ref(variant: str, file: str) -> dict:
    return {"file": f"{variant}/{file}", "sha256": _require_manifest(variant)["files"][file]}


def build(name: str, size: int | None = None, seed: int = 0, progress=None) -> Dataset:
    """Materialize a dataset in memory (no cache); see the module docstring. `progress(transitions,
    episodes)` hears of every finished episode, counted over the whole dataset."""
    variant, quality = parse_name(name)
    behavior = behavior_of(name)
    size = size or size_of(name)
    if size < 2:
        raise UserError(f"--size must be at least 2, got {size}")
    t0 = time.time()
    policies, parts = [], []

    def collect_part(params, n, segment=0):
        before = (sum(len(p["arrays"]["rewards"]) for p in parts), sum(len(p["episode_returns"]) for p in parts))
        tell = progress and (lambda t, e: progress(before[0] + t, before[1] + e))
        parts.append(collect(variant, params, n, seed, segment, progress=tell))

    if quality == "random":
        collect_part(None, size)
    elif quality in ("medium", "expert"):
        collect_part(load_policy(behavior, f"{quality}.npz"), size)
        policies.append(_policy_ref(behavior, f"{quality}.npz"))
    elif quality == "medium-expert":  # exactly medium(size/2) followed by expert(size/2), as D4RL
        half = size // 2
        for q, n in (("medium", half), ("expert", size - half)):
            collect_part(load_policy(behavior, f"{q}.npz"), n)
            policies.append(_policy_ref(behavior, f"{q}.npz"))
    else:  # medium-replay: the random phase, then K snapshots each collecting its share
        rep = _require_manifest(behavior)["replay"]
        counts = _split(size, [s["fraction"] for s in rep["segments"]])
        for j, (seg, n) in enumerate(zip(rep["segments"], counts)):
            if n == 0:
                continue
            params = None if seg["file"] is None else load_policy(behavior, seg["file"])
            collect_part(params, n, segment=j)
            if seg["file"] is not None:
                policies.append({**_policy_ref(behavior, seg["file"]), "transitions": n, "step": seg["step"]})
    arrays = {k: np.concatenate([p["arrays"][k] for p in parts]) for k in FIELDS}
    returns = [r for p in parts for r in p["episode_returns"]]
    base, _ = envs.parse_variant(variant)
    card = {
        "name": name,
        "env": variant,
        "base_env": envs.BASE_ENVS[base],
        "shift": envs.describe(variant),
        "quality": quality,
        "behavior": behavior,
        "policy": policies or "uniform random actions",
        "actions": "sampled from the tanh-Gaussian policy" if policies else "uniform in the action box",
        "returns": _returns_summary(returns),
        "normalized_return_mean": float(normalized_score(variant, np.mean(returns))),
        "normalized_return_std": float(np.std([normalized_score(variant, r) for r in returns])),
        "episodes": len(returns),
        "mean_length": len(arrays["rewards"]) / len(returns),
        "d4rl_reference": reference.d4rl_reference(name),  # None for a shifted variant
        "size": int(len(arrays["rewards"])),
        "seed": seed,
        "bosa_version": bosa.__version__,
        "machine": provenance.machine(),
        "command": f"bosa data make {name} --size {size} --seed {seed}",
        "seconds": round(time.time() - t0, 2),
    }
    if quality == "medium-replay":
        card["approximation"] = _require_manifest(behavior)["replay"]["note"]
    ds = Dataset(**arrays, metadata=card)
    if variant != base and base in oracle.RESTORABLE:  # how far the rows are from the base env's dynamics
        truth = oracle.true_next(ds, base)
        tolerance = oracle.filter_tolerance(ds.obs_dim, BOSA.kl_weight, BOSA.filter_threshold)
        card["oracle"] = {"target_env": base, "units": "this dataset's state std", **oracle.summary(oracle.squared_mismatch(ds, truth, ds.normalization()[1]), truth.restorable, tolerance)}
    return ds


def _split(size: int, fractions) -> list[int]:
    """Integer counts proportional to `fractions`, summing to `size` (largest remainders)."""
    f = np.asarray(fractions, np.float64) / np.sum(fractions)
    raw = f * size
    counts = np.floor(raw).astype(int)
    for i in np.argsort(-(raw - counts), kind="stable")[: size - counts.sum()]:
        counts[i] += 1
    return counts.tolist()


def array_digest(arrays: dict) -> str:
    h = hashlib.sha256()
    for k in FIELDS:
        h.update(k.encode())
        h.update(np.ascontiguousarray(arrays[k]).tobytes())
    return h.hexdigest()


def to_build(name: str, size: int | None = None, seed: int = 0) -> int:
    """Transitions `make(name, size, seed)` collects: 0 when the dataset is cached. A name
    without behavior policies is refused here, before any work."""
    variant, quality = parse_name(name)
    if quality != "random":
        _require_manifest(behavior_of(name))
    size = size or size_of(name)
    return 0 if files.zip_intact(cache_path(name, size, seed)) else size


def make(name: str, size: int | None = None, seed: int = 0, log=None) -> Path:
    """Materialize `name` into the cache (atomically) unless it is there; return the npz path.
    With `log`, say so and show the build's progress (`bosa.progress`) on stderr."""
    from bosa import rates
    from bosa.progress import Progress

    size = size or size_of(name)
    path = cache_path(name, size, seed)
    if not to_build(name, size, seed):
        return path
    if log:
        damaged = f" ({path} is damaged: rebuilding it)" if path.exists() else ""
        log(f"materializing {name}: {size} transitions, seed {seed}{damaged}")
    with Progress(log is not None) as bar:
        bar.phase(name, size, unit="transitions")
        ds = build(name, size, seed, progress=lambda done, episodes: bar.advance(done, f"{episodes} episodes"))
    rates.record(rates.COLLECT, size, ds.metadata["seconds"], cold=True)
    ds.metadata["sha256"] = array_digest(ds.arrays())
    _save(ds, path)
    atomic.write_json(path.with_suffix(".json"), ds.metadata)
    if log:
        c = ds.metadata
        log(f"{path}: {c['returns']['episodes']} episodes, return {c['returns']['mean']:.1f} ± {c['returns']['std']:.1f}, {c['seconds']} s")
    return path


def load_named(name: str, size: int | None = None, seed: int = 0) -> Dataset:
    """`bosa.data.load(NAME)`: the cached dataset, materialized first if it is missing (saying so
    on stderr: a 1M-transition dataset takes minutes, and a silent wait looks like a hang)."""
    path = make(name, size, seed, log=lambda message: print(message, file=sys.stderr, flush=True))
    return _load(path)


def _save(ds: Dataset, path: Path):
    """Validated (dims, bounds, NaN) and written atomically by `bosa.data.formats`."""
    from bosa.data import formats
    from bosa.data.validate import check

    check(ds.arrays(), ds.metadata["env"], source=ds.metadata["name"])
    formats.save(ds, path)


def _load(path: Path) -> Dataset:
    from bosa.data import formats

    return formats.load(path)


# --------------------------------------------------------------------------- export


def _pick(variant: str, curve: list[dict], sampled) -> tuple[dict, dict, dict]:
    """(medium, expert, what the medium was matched to) by `MEDIUM_RULE`; `sampled(step,
    episodes)` is a snapshot's sampled-action evaluation summary."""
    snaps = [c for c in curve if c["step"] > 0]
    if not snaps:
        raise UserError("the run has no evaluated snapshots yet")
    top = sorted(snaps, key=lambda c: c["return_mean"], reverse=True)[:5]
    expert = max(top, key=lambda c: sampled(c["step"])["return_mean"])
    early = [c for c in snaps if c["step"] < expert["step"] and c["return_mean"] >= expert["return_mean"] / 6] or [expert]
    base, shifts = envs.parse_variant(variant)
    ref = reference.d4rl_reference(f"{base}-medium")
    if shifts:
        base_manifest = _require_manifest(base)
        fraction = base_manifest["medium"]["stochastic_return_mean"] / base_manifest["expert"]["stochastic_return_mean"]
        goal = fraction * sampled(expert["step"])["return_mean"]
        medium = min(early, key=lambda c: abs(sampled(c["step"], MEDIUM_EPISODES)["return_mean"] - goal))
        return medium, expert, {"base_env_fraction_of_expert": fraction, "sampled_return_goal": goal}
    if ref is not None and ref["mean_length"] is not None and ref["mean_length"] < MAX_EPISODE_STEPS:
        medium = min(early, key=lambda c: abs(sampled(c["step"], MEDIUM_EPISODES)["length_mean"] - ref["mean_length"]))
        return medium, expert, {"d4rl_mean_length": ref["mean_length"], "sampled_mean_length": sampled(medium["step"], MEDIUM_EPISODES)["length_mean"]}
    medium = next(c for c in snaps if c["return_mean"] >= expert["return_mean"] / 3)
    return medium, expert, {"fraction_of_expert_training_return": 1 / 3}


def export(variant: str, run_dir=None, out_dir=None, k: int = 8, log=print) -> dict:
    """Write medium, expert and K replay snapshots (float16) and the manifest; see module doc."""
    run = Path(run_dir) if run_dir else sac.run_dir(variant)
    out_root = Path(out_dir) if out_dir else policies_dir()
    out = out_root / variant
    curve = sac.load_curve(run)
    state_meta = checkpoint.load_meta(run / "state.msgpack")
    cfg = state_meta["config"]
    evaluated = {}

    def sampled(step, episodes=10):
        if (step, episodes) not in evaluated:
            params = _as_float16(sac.load_snapshot(run / "snapshots" / f"step{step:07d}.npz"))
            evaluated[step, episodes] = evaluate_params(variant, params, episodes, seed=2, stochastic=True)
        return evaluated[step, episodes]

    sampled_return = lambda step: sampled(step)["return_mean"]
    medium, expert, matched = _pick(variant, curve, sampled)
    snap = lambda c: run / "snapshots" / f"step{c['step']:07d}.npz"

    # replay segments: uniform random first, then K intervals up to the replay's end (`REPLAY_RULE`)
    m_step, replay_matched = _replay_end(variant, run, curve, medium["step"], expert["step"], sampled_return(expert["step"]))
    start = min(cfg["start_steps"], m_step)
    steps = [c["step"] for c in curve if 0 < c["step"] <= m_step]
    edges = np.linspace(start, m_step, k + 1)
    true = _true_buffer(run, m_step)
    segments = [{"file": None, "step": None, "covers": [0, start], "fraction": start / m_step}]
    chosen = {}
    for a, b in zip(edges[:-1], edges[1:]):
        seg = {"covers": [float(a), float(b)], "fraction": (b - a) / m_step}
        if true is None:  # no buffer kept: the snapshot nearest the interval's midpoint
            s = min(steps, key=lambda x: abs(x - (a + b) / 2))
        else:  # the snapshot near the interval whose sampled-action return best matches the buffer's
            near = [x for x in steps if a - cfg["snapshot_every"] <= x <= b + cfg["snapshot_every"]]
            near = near or [min(steps, key=lambda x: abs(x - (a + b) / 2))]
            seg["true_episode_return"] = _interval_return(true, a, b)
            s = min(near, key=lambda x: abs(sampled_return(x) - seg["true_episode_return"]))
            seg["snapshot_sampled_return"] = sampled_return(s)
        chosen.setdefault(s, f"replay-{len(chosen):02d}.npz")
        segments.append({"file": chosen[s], "step": s, **seg})

    segments = [s for s in segments if s["fraction"] > 0]
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.npz"):
        old.unlink()
    files = {}
    writes = {"medium.npz": snap(medium), "expert.npz": snap(expert)}
    writes.update({f: run / "snapshots" / f"step{s:07d}.npz" for s, f in chosen.items()})
    for fname, src in writes.items():
        with np.load(src) as z:
            sac._atomic_npz(out / fname, {key: z[key].astype(np.float16) for key in z.files})
        files[fname] = sha256(out / fname)

    def info(c, fname):
        params = sac.load_snapshot(out / fname)  # the float16 weights, as shipped
        ev = evaluate_params(variant, params, 10, seed=1)
        beh = evaluate_params(variant, params, 10, seed=1, stochastic=True)
        return {
            "file": fname,
            "step": c["step"],
            "training_eval_return": c["return_mean"],
            "return_mean": ev["return_mean"],
            "return_std": ev["return_std"],
            "normalized_mean": ev["normalized_mean"],
            "normalized_std": ev["normalized_std"],
            "stochastic_return_mean": beh["return_mean"],
            "stochastic_return_std": beh["return_std"],
            "episodes": 10,
        }

    man = {
        "variant": variant,
        "bosa_version": bosa.__version__,
        "algo": "SAC (bosa.zoo.sac), 256x256 tanh-Gaussian actor, twin critics, learned temperature",
        "steps": state_meta["env_steps"],
        "planned_steps": state_meta["steps"],  # more than `steps` only when a run in progress was exported
        "training_seed": cfg["seed"],
        "config": cfg,
        "rule": MEDIUM_RULE,
        "replay_rule": REPLAY_RULE,
        "medium_matched": matched,
        "evaluation": "returns over 10 episodes (eval seeds disjoint from training) of the float16 "
        "weights: deterministic (tanh of the mean) and stochastic (sampled, as datasets are)",
        "medium": info(medium, "medium.npz"),
        "expert": info(expert, "expert.npz"),
        "replay": {
            "size": m_step,
            "end_matched": replay_matched,
            "episode_return_mean": None if true is None else float(_episode_returns(true["rew"], true["terminal"] | true["timeout"]).mean()),
            "segments": segments,
            "note": (
                f"approximates the SAC replay buffer up to step {m_step}: {start} uniform-random "
                f"transitions, then {len(segments) - 1} intervals each collected by the snapshot nearest "
                "its midpoint (sampled actions); the real buffer has a new policy every update"
            ),
        },
        "curve": [[c["step"], round(c["return_mean"], 2)] for c in curve],
        "files": files,
    }
    man["replay"]["closeness"] = _closeness(variant, run, m_step, out_root, man, log)
    atomic.write_json(out / "manifest.json", man)
    log(f"exported {variant} to {out}: medium step {medium['step']}, expert step {expert['step']}")
    return man


def _replay_end(variant: str, run: Path, curve: list[dict], medium_step: int, expert_step: int, expert_return: float) -> tuple[int, dict]:
    """(the step the medium-replay buffer ends at, what it was matched to) by `REPLAY_RULE`."""
    base, shifts = envs.parse_variant(variant)
    ref = reference.d4rl_reference(f"{base}-medium-replay")
    base_manifest = _require_manifest(base) if shifts else None
    if shifts and base_manifest.get("replay", {}).get("episode_return_mean") is None:
        return medium_step, {"medium_step": medium_step}
    if not shifts and (ref is None or ref.get("episodes") is None):
        return medium_step, {"medium_step": medium_step}
    kept = max((int(p.stem.split("-")[1]) for p in run.glob("buffer-*.npz")), default=0)
    true = _true_buffer(run, min(expert_step, kept)) if kept else None
    if true is None:
        return medium_step, {"medium_step": medium_step}
    ends = np.flatnonzero(true["terminal"] | true["timeout"]) + 1
    candidates = [c["step"] for c in curve if 0 < c["step"] <= len(true["rew"])]

    def episodes(s):  # complete episodes in the buffer's first s rows, and a cut-off last one
        done = int(np.searchsorted(ends, s, side="right"))
        return done + int(s > (ends[done - 1] if done else 0))

    if not shifts:
        end = min(candidates, key=lambda s: abs(episodes(s) - ref["episodes"]))
        return end, {"d4rl_episodes": ref["episodes"], "buffer_episodes": episodes(end)}
    fraction = base_manifest["replay"]["episode_return_mean"] / base_manifest["expert"]["stochastic_return_mean"]
    mean_return = lambda s: float(_episode_returns(true["rew"][:s], (true["terminal"] | true["timeout"])[:s]).mean())
    end = min(candidates, key=lambda s: abs(mean_return(s) - fraction * expert_return))
    return end, {"base_env_fraction_of_expert": fraction, "buffer_return_goal": fraction * expert_return, "buffer_return": mean_return(end)}


def _true_buffer(run: Path, m_step: int) -> dict | None:
    """The run's real replay buffer up to step `m_step` (D4RL's medium-replay), if kept."""
    buffers = sorted(run.glob("buffer-*.npz"), key=lambda p: int(p.stem.split("-")[1]))
    if not buffers or int(buffers[-1].stem.split("-")[1]) < m_step:
        return None
    with np.load(buffers[-1]) as z:
        return {k: z[k][:m_step] for k in ("obs", "rew", "terminal", "timeout")}


def _interval_return(true: dict, a: float, b: float) -> float:
    """Mean return of the buffer's episodes that start in [a, b) (completed or not)."""
    ends = np.flatnonzero(true["terminal"] | true["timeout"]) + 1
    starts = np.concatenate([[0], ends])
    bounds = [(s, e) for s, e in zip(starts, np.append(ends, len(true["rew"]))) if a <= s < b and e > s]
    if not bounds:
        return float(true["rew"][int(a) : int(b)].sum())
    return float(np.mean([true["rew"][s:e].sum() for s, e in bounds]))


def _as_float16(params):
    return jax.tree.map(lambda x: jnp.asarray(np.asarray(x, np.float16), jnp.float32), params)


def _closeness(variant, run: Path, m_step: int, out_root: Path, man: dict, log) -> dict | None:
    """Compare the regenerated medium-replay with the true buffer prefix, when the run kept it."""
    true = _true_buffer(run, m_step)
    if true is None:
        return None
    true_ret = _episode_returns(true["rew"], true["terminal"] | true["timeout"])
    # write the manifest first so `build` can load the policies through the normal checked path
    atomic.write_json(out_root / variant / "manifest.json", man)
    old = os.environ.get("BOSA_ZOO_POLICIES")
    os.environ["BOSA_ZOO_POLICIES"] = str(out_root)
    try:
        ds = build(f"{variant}-medium-replay", m_step, seed=0)
    finally:
        if old is None:
            os.environ.pop("BOSA_ZOO_POLICIES")
        else:
            os.environ["BOSA_ZOO_POLICIES"] = old
    regen_ret = ds.episode_returns()
    obs_std = true["obs"].std(0) + 1e-3
    stats = lambda r: {"episodes": len(r), "mean": float(np.mean(r)), "std": float(np.std(r)), "median": float(np.median(r))}
    return {
        "true_buffer_episode_returns": stats(true_ret),
        "regenerated_episode_returns": stats(regen_ret),
        "reward_per_step": [float(true["rew"].mean()), float(ds.rewards.mean())],
        "obs_mean_gap_in_true_std": float(np.max(np.abs(true["obs"].mean(0) - ds.observations.mean(0)) / obs_std)),
        "obs_std_ratio_range": [float(np.min(ds.observations.std(0) / obs_std)), float(np.max(ds.observations.std(0) / obs_std))],
    }


def _episode_returns(rew, ends) -> np.ndarray:
    idx = np.flatnonzero(ends) + 1
    return np.array([s.sum() for s in np.split(rew, idx) if len(s)])


# --------------------------------------------------------------------------- status


def print_status(console):
    from rich.table import Table

    table = Table(title=f"zoo runs in {sac.data_root() / 'zoo-runs'}")
    for col in ("variant", "steps done / planned", "latest eval", "best eval", "exported: return (normalized)"):
        table.add_column(col)
    for v in ZOO_VARIANTS:
        run = sac.run_dir(v)
        curve = sac.load_curve(run)
        done = planned = "-"
        if (run / "state.msgpack").exists():
            meta = checkpoint.load_meta(run / "state.msgpack")
            done, planned = meta["env_steps"], meta["steps"]
        latest = f"{curve[-1]['return_mean']:.0f} @ {curve[-1]['step']}" if curve else "-"
        best = max(curve, key=lambda c: c["return_mean"]) if curve else None
        m = manifest(v)
        table.add_row(
            v, f"{done} / {planned}", latest, f"{best['return_mean']:.0f} @ {best['step']}" if best else "-",
            f"medium {m['medium']['return_mean']:.0f} ({m['medium']['normalized_mean']:.0f}), "
            f"expert {m['expert']['return_mean']:.0f} ({m['expert']['normalized_mean']:.0f})"
            if m
            else "no",
        )
    console.print(table)
