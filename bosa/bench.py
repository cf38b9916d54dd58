"""`bosa bench`: training throughput on this machine, and its efficiency against a matmul peak.

For each algorithm at the paper's sizes (hopper dims, batch 256, 256-256 networks, 750-750
CVAEs) it times `chunk` updates of the engine's own jitted scan (compilation excluded by a
warm-up call) and counts the matmul FLOPs of one update from its jaxpr, following the branches
a real update takes (the delayed actor runs every other step, so two consecutive updates are
counted and averaged). Efficiency = achieved matmul FLOP/s / the FLOP/s of an n×n f32 matmul
measured in the same run: a ratio that carries across machines. With `phases`, every algorithm's
pre-training phases too (dynamics ensembles, priors, classifiers, CVAEs), each labelled by its
`bosa.rates` key, the numbers `bosa.rates.DEFAULTS` holds for a machine that has not run them.
"""

from __future__ import annotations

import math
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jcore

from bosa import algos, engine, rates
from bosa.algos import api, common, dynamics
from bosa.data.dataset import SOURCE, TARGET
from bosa.zoo import provenance

OBS_DIM, ACT_DIM = 11, 3  # hopper


def matmul_peak(n: int, seconds: float = 1.0) -> float:
    """FLOP/s of a jitted n×n @ n×n float32 matmul (chained so calls cannot overlap)."""
    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32) / math.sqrt(n)
    f = jax.jit(lambda x: x @ a)
    x = f(a).block_until_ready()
    reps, t = 0, time.perf_counter()
    while time.perf_counter() - t < seconds:
        x = f(x)
        reps += 1
    x.block_until_ready()
    return 2 * n**3 * reps / (time.perf_counter() - t)


def _sub_jaxpr(eqn):
    for name in ("jaxpr", "call_jaxpr", "fun_jaxpr"):
        sub = eqn.params.get(name)
        if sub is not None:
            return sub if isinstance(sub, jcore.ClosedJaxpr) else jcore.ClosedJaxpr(sub, ())
    return None


def matmul_flops(fn, *args) -> tuple[float, tuple]:
    """(matmul FLOPs of `fn(*args)`, its outputs), evaluating its jaxpr so that each `cond`
    counts only the branch it takes."""
    total = 0.0

    def run(closed: jcore.ClosedJaxpr, *vals):
        nonlocal total
        env = {}
        read = lambda v: v.val if isinstance(v, jcore.Literal) else env[v]
        for var, val in zip(closed.jaxpr.constvars, closed.consts):
            env[var] = val
        for var, val in zip(closed.jaxpr.invars, vals):
            env[var] = val
        for eqn in closed.jaxpr.eqns:
            ins = [read(v) for v in eqn.invars]
            name, sub = eqn.primitive.name, _sub_jaxpr(eqn)
            if name == "while":
                raise NotImplementedError("while loops inside an update are not counted")
            if name == "scan":  # e.g. a model rollout: the body once, on the first step, times the length
                p, before = eqn.params, total
                n_in = p["num_consts"] + p["num_carry"]
                run(p["jaxpr"], *ins[:n_in], *(x[0] for x in ins[n_in:]))
                total += (p["length"] - 1) * (total - before)
                outs = eqn.primitive.bind(*ins, **p)
            elif name == "cond":
                outs = run(eqn.params["branches"][int(ins[0])], *ins[1:])
            elif sub is not None and name not in ("custom_vjp_call",):
                outs = run(sub, *ins)
            else:
                outs = eqn.primitive.bind(*ins, **eqn.params)
                outs = outs if eqn.primitive.multiple_results else [outs]
                if name == "dot_general":
                    (contract, _), _ = eqn.params["dimension_numbers"]
                    k = np.prod([ins[0].shape[d] for d in contract])
                    total += 2.0 * np.prod(outs[0].shape) * k
            for var, val in zip(eqn.outvars, outs):
                env[var] = val
        return [read(v) for v in closed.jaxpr.outvars]

    closed = jax.make_jaxpr(fn)(*args)
    outs = run(closed, *jax.tree.leaves(args))
    return total, jax.tree.unflatten(jax.tree.structure(jax.eval_shape(fn, *args)), outs)


def _synthetic_data(n: int, seed: int = 0):
    """Random hopper-shaped transitions, the first half target rows and the rest source rows
    (throughput does not depend on the values)."""
    rng = np.random.default_rng(seed)
    return {
        "observations": jnp.asarray(rng.normal(size=(n, OBS_DIM)), jnp.float32),
        "actions": jnp.asarray(rng.uniform(-1, 1, (n, ACT_DIM)), jnp.float32),
        "rewards": jnp.asarray(rng.normal(size=n), jnp.float32),
        "next_observations": jnp.asarray(rng.normal(size=(n, OBS_DIM)), jnp.float32),
        "terminals": jnp.zeros(n, jnp.float32),
        "domain": jnp.where(jnp.arange(n) < n // 2, TARGET, SOURCE).astype(jnp.int32),
    }


def bench_phase(phase: api.Phase, state, data, spec: api.Spec, chunk: int = 20, seconds: float = 3.0) -> dict:
    """Updates/s of the engine's jitted chunk and matmul FLOPs per update (mean of 2 consecutive
    updates). Each timed chunk is paired with 256² and 1024² matmul peaks measured right before
    it, under the same machine load; the fractions are medians of the paired ratios."""
    sample = engine.sampler(phase, spec)
    run = engine.chunk_fn(phase.update, sample)
    key = jax.random.PRNGKey(1)
    state, _, _ = run(state, data, key, chunk)  # compile and warm up
    jax.block_until_ready(state)
    times, peaks, start = [], {256: [], 1024: []}, time.perf_counter()
    while time.perf_counter() - start < seconds or len(times) < 3:
        for n in peaks:
            peaks[n].append(matmul_peak(n, seconds=0.1))
        t = time.perf_counter()
        state, metrics, _ = run(state, data, jax.random.fold_in(key, len(times)), chunk)
        jax.block_until_ready((state, metrics))
        times.append(time.perf_counter() - t)
    flops, s = 0.0, state
    for i in range(2):
        batch = sample(data, jax.random.PRNGKey(i))
        f, (s, _) = matmul_flops(phase.update, s, batch, jax.random.PRNGKey(i))
        flops += f / 2
    achieved = chunk * flops / np.array(times)
    out = {"updates_per_s": chunk / float(np.median(times)), "matmul_flops_per_update": flops, "flop_per_s": float(np.median(achieved))}
    for n, p in peaks.items():
        out[f"peak_{n}"] = float(np.median(p))
        out[f"fraction_of_peak_{n}"] = float(np.median(achieved / np.array(p)))
    return out


def _columns(algo, config, states: dict, data: dict | None) -> dict:
    """Zeros in place of the per-transition columns `algo`'s phases add (their shapes traced from
    each `finish`, never run: throughput does not depend on the values)."""
    out = {}
    for p in algo.phases(config, api.Phase("main", 1, algo.init, algo.update)):
        if p.finish is not None and data is not None:
            shapes = jax.eval_shape(p.finish, states[p.name], data, jax.random.PRNGKey(0))[1]
            out.update({k: jnp.zeros(s.shape, s.dtype) for k, s in shapes.items()})
    return out


def cases(names=None, batch_size: int = 256, spec: api.Spec | None = None, data: dict | None = None, phases: bool = False) -> dict:
    """{label: (phase, initial state or None, extra data columns)} for the CVAE pre-training
    phases, the dynamics ensemble and each algorithm; with `phases`, each algorithm's pre-training
    phases by their rates key."""
    out = {
        "cvae-behavior": (common.cvae_phase("behavior", 1, ("observations",), "actions", batch_size=batch_size), None, {}),
        "cvae-transition-x5": (common.cvae_phase("dynamics", 1, ("observations", "actions"), "next_observations", members=5, batch_size=batch_size), None, {}),
        "dynamics-x7": (dynamics.phase("dynamics", 1, batch_size=batch_size), None, {}),
    }  # fmt: skip
    for name in (n for n in algos.NAMES if names is None or n in names):
        algo = algos.get(name)
        config = algo.Config()
        states = engine.templates(algo, config, spec)
        columns = _columns(algo, config, states, data)
        out[name] = (api.Phase("main", 1, algo.init, algo.update, batch_size), states["main"], columns)
        if phases:
            for p in algo.phases(config, out[name][0])[:-1]:
                out.setdefault(rates.phase_key(algo.name, p, config), (p, states[p.name], columns))
    named = lambda label: label in names or label.partition("/")[0].partition("-")[0] in names  # a phase with its algorithm
    return {k: v for k, v in out.items() if names is None or named(k)}


def run(names=None, chunk: int = 20, seconds: float = 3.0, rows: int = 100_000, batch_size: int = 256, log=None, phases: bool = False) -> dict:
    """Benchmark every case (or those in `names`; with `phases`, every pre-training phase too) at
    paper sizes on synthetic hopper-shaped data."""
    data = _synthetic_data(rows)
    spec = api.Spec(OBS_DIM, ACT_DIM, np.zeros(OBS_DIM, np.float32), np.ones(OBS_DIM, np.float32), rows // 2, rows - rows // 2)
    results = {}
    for label, (phase, state, columns) in cases(names, batch_size, spec, data, phases).items():
        if log:
            log(f"benchmarking {label} ...")
        state = state if state is not None else engine.init_state(phase.init, jax.random.PRNGKey(0), spec, None)
        results[label] = bench_phase(phase, state, {**data, **columns}, spec, chunk, seconds)
    return {"device": str(jax.devices()[0]), "machine": provenance.machine(), "batch_size": batch_size, "results": results}
