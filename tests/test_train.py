import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import serialization

from bosa import algos, checkpoint, cli, engine, train
from bosa.data import mix
from bosa.errors import UserError
from bosa.algos import api, common
from bosa.engine import phase_code, plan
from bosa.data import save
from hopper_controller import rollouts

TESTS = Path(__file__).parent
# SPOT with tiny networks: a pre-training phase (behavior CVAE) and the main phase.
SPOT_SETS = [
    "hidden=16,16", "vae_hidden=16", "vae_steps=100", "vae_batch_size=32", "batch_size=32",
    "steps=300", "chunk=50", "checkpoint_every=100", "eval_every=1000", "eval_episodes=1",
]  # fmt: skip


@pytest.fixture(scope="module")
def data_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "hopper.npz"
    save(rollouts(1000, seed=0), path)
    return path


def _rows(path):
    return [{k: v for k, v in r.items() if k != "updates_per_s"} for r in csv.DictReader(open(path))]


RUN = """
import os, signal, sys
from pathlib import Path
from bosa import checkpoint
from bosa.train import run as run_cli
kill_at, calls, real_save = int(sys.argv[1]), [0], checkpoint.save
def save_or_die(path, state, **meta):  # SIGKILL just before checkpoint write number `kill_at`
    calls[0] += 1
    if calls[0] == kill_at:
        os.kill(os.getpid(), signal.SIGKILL)
    real_save(path, state, **meta)
checkpoint.save = save_or_die
if sys.argv[2] == "--resume":  # `bosa train --out DIR --resume` alone
    run_cli(None, None, out=Path(sys.argv[3]), resume=True, progress=False, reuse_phases=False)
else:
    run_cli("spot", sys.argv[2], out=Path(sys.argv[3]), sets=sys.argv[4:], progress=False, reuse_phases=False)
"""


@pytest.mark.slow
def test_resume_after_kill_gives_bit_identical_parameters(tmp_path, data_file):
    # Separate processes sharing a persistent compilation cache: compiled once, then reused.
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "jax-cache"), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    run = lambda *args: subprocess.run([sys.executable, "-c", RUN, *map(str, args)], capture_output=True, env=env)
    killed, straight = tmp_path / "killed", tmp_path / "straight"
    proc = run(3, data_file, killed, *SPOT_SETS)  # saves: behavior@100, main@100, (killed before) main@200
    assert proc.returncode == -9, proc.stderr.decode()[-2000:]
    assert checkpoint.load_meta(killed / "checkpoints" / "behavior.ckpt")["step"] == 100
    assert checkpoint.load_meta(killed / "checkpoints" / "main.ckpt")["step"] == 100
    assert [r["step"] for r in _rows(killed / "metrics.csv")] == ["50", "100", "150", "200"]  # ahead of the checkpoint

    for proc in (run(0, "--resume", killed), run(0, data_file, straight, *SPOT_SETS)):
        assert proc.returncode == 0, proc.stderr.decode()[-2000:]
    for name in ("behavior.ckpt", "main.ckpt"):  # every parameter and optimizer moment, bit for bit
        a, b = (serialization.msgpack_restore((d / "checkpoints" / name).read_bytes()) for d in (killed, straight))
        assert serialization.msgpack_serialize(a["state"]) == serialization.msgpack_serialize(b["state"])
        meta_a, meta_b = json.loads(a["meta"]), json.loads(b["meta"])
        assert meta_a.pop("wall_s") > 0 and meta_b.pop("wall_s") > 0 and meta_a == meta_b
    assert checkpoint.load_meta(killed / "checkpoints" / "main.ckpt")["step"] == 300
    assert _rows(killed / "metrics.csv") == _rows(straight / "metrics.csv")
    assert _rows(killed / "evals.csv") == _rows(straight / "evals.csv")


@pytest.mark.slow
def test_nan_in_a_batch_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path):
    td3bc = algos.get("td3bc")

    def poisoned_update(state, batch, key):  # a NaN reward in every batch from step 150 on
        nan = jnp.where(state.step >= 150, jnp.nan, 0.0)
        return td3bc.update(state, {**batch, "rewards": batch["rewards"] + nan}, key)

    algo = td3bc.replace(update=poisoned_update)
    config, train_cfg = engine.resolve(algo, ["hidden=16,16", "batch_size=32", "steps=300", "chunk=50", "checkpoint_every=50", "eval_every=1000"])
    with pytest.raises(engine.TrainingDiverged) as err:
        engine.train(algo, rollouts(500), "hopper", tmp_path / "run", config, train_cfg)
    message = str(err.value)
    assert "\n" not in message and "critic_loss" in message and "steps 151-200" in message
    assert "checkpoint (step 150)" in message
    ckpt = tmp_path / "run" / "checkpoints" / "main.ckpt"
    template = engine.templates(algo, config, engine.make_spec(mix(rollouts(500))))["main"]
    state, meta = checkpoint.load(ckpt, template)
    assert meta["step"] == 150 and int(state.step) == 150
    assert all(np.isfinite(x).all() for x in jax.tree.leaves(state) if np.issubdtype(np.asarray(x).dtype, np.floating))
    assert [r["step"] for r in _rows(tmp_path / "run" / "metrics.csv")] == ["50", "100", "150"]


def test_unknown_set_key_is_a_one_line_error(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["bosa", "train", "--algo", "td3bc", "--target", "hopper-medium", "--set", "alhpa=3"])
    with pytest.raises(SystemExit) as exit_:
        cli.main()
    err = capsys.readouterr().err
    assert exit_.value.code == 2
    assert err.count("\n") == 1 and err.startswith("error: unknown --set key 'alhpa' for td3bc")


def test_set_values_are_parsed_by_field_type():
    algo = algos.get("spot")
    config, train_cfg = engine.resolve(algo, ["hidden=32,32", "lam=0.5", "density=iwae", "target_ratio=0.25", "chunk=7"])
    assert config.hidden == (32, 32) and config.lam == 0.5 and config.density == "iwae"
    assert train_cfg.target_ratio == 0.25 and train_cfg.chunk == 7
    assert engine.resolve(algo, ["target_ratio=none"])[1].target_ratio is None
    with pytest.raises(UserError, match="expected int"):
        engine.resolve(algo, ["chunk=1.5"])


def test_an_algorithm_s_engine_defaults_sit_under_set():
    """BCQ trains on its paper's batch of 100 (DARA on BCQ too), the others on the engine's 256."""
    assert engine.resolve(algos.get("bcq"))[1].batch_size == 100
    assert engine.resolve(algos.get("dara", ["base=bcq"]))[1].batch_size == 100
    assert engine.resolve(algos.get("bcq"), ["batch_size=256"])[1].batch_size == 256
    assert engine.resolve(algos.get("td3bc"))[1].batch_size == 256


def test_precomputed_columns_and_target_ratio_reach_every_batch(tmp_path):
    """A pre-training phase adds a per-transition column (as BOSA's filter); batches are 25% target."""

    def finish(state, data, key):
        return state, {"is_source": (data["domain"] == 1).astype(jnp.float32)}

    mark = api.Phase("mark", 0, lambda key, spec, config: {"unused": jnp.zeros(())}, lambda s, b, k: (s, {}), finish=finish)
    bc = algos.get("bc")

    def update(state, batch, key):
        state, metrics = bc.update(state, batch, key)
        return state, {**metrics, "source_fraction": batch["is_source"].mean()}

    algo = bc.replace(pretrain=lambda config: (mark,), update=update)
    data = mix(rollouts(300), [rollouts(200, seed=1, variant="hopper-mass")])
    config, train_cfg = engine.resolve(algo, ["hidden=8", "batch_size=64", "target_ratio=0.25", "steps=40", "chunk=20", "eval_every=1000", "eval_episodes=1"])
    engine.train(algo, data, "hopper", tmp_path / "run", config, train_cfg)
    assert [float(r["source_fraction"]) for r in _rows(tmp_path / "run" / "metrics.csv")] == [0.75, 0.75]
    assert json.loads((tmp_path / "run" / "columns.json").read_text()) == {"mark": {"is_source": {"target": 0.0, "source": 1.0}}}
    with np.load(tmp_path / "run" / "columns-mark.npz") as f:
        np.testing.assert_array_equal(f["is_source"], data.domain)


def test_a_metric_added_since_a_run_started_widens_its_log_on_resume(tmp_path):
    path = tmp_path / "metrics.csv"
    log = engine.CsvLog(path, None)
    log.write({"step": 1, "loss": 0.5})
    log.write({"step": 2, "loss": 0.4})
    resumed = engine.CsvLog(path, keep_until=1)  # as after a checkpoint at step 1, by newer code
    resumed.write({"step": 2, "loss": 0.3, "td_only": 0.2})
    assert list(csv.DictReader(path.open())) == [{"step": "1", "loss": "0.5", "td_only": ""}, {"step": "2", "loss": "0.3", "td_only": "0.2"}]


def test_eval_and_checkpoint_every_zero_mean_only_at_the_end(tmp_path):
    algo = algos.get("bc")
    sets = ["hidden=8", "batch_size=32", "steps=30", "chunk=10", "eval_every=0", "checkpoint_every=0", "eval_episodes=1"]
    config, train_cfg = engine.resolve(algo, sets)
    engine.train(algo, rollouts(200), "hopper", tmp_path / "run", config, train_cfg)
    assert [r["step"] for r in _rows(tmp_path / "run" / "evals.csv")] == ["30"]
    assert checkpoint.load_meta(tmp_path / "run" / "checkpoints" / "main.ckpt")["step"] == 30


@pytest.mark.slow
def test_existing_run_dir_needs_resume_and_the_same_config(tmp_path, data_file):
    sets = ["hidden=8", "batch_size=16", "steps=20", "chunk=10", "eval_every=1000", "eval_episodes=1"]
    train.run("td3bc", str(data_file), out=tmp_path / "r", sets=sets, progress=False)
    with pytest.raises(UserError, match="--resume"):
        train.run("td3bc", str(data_file), out=tmp_path / "r", sets=sets, progress=False)
    with pytest.raises(UserError, match="config.alpha was 2.5, now 3.0"):
        train.run("td3bc", str(data_file), out=tmp_path / "r", resume=True, sets=[*sets, "alpha=3"], progress=False)
    stored = json.loads((tmp_path / "r" / "config.json").read_text())
    del stored["config"]["alpha"], stored["train"]["eval_episodes"]  # as if written before they existed
    (tmp_path / "r" / "config.json").write_text(json.dumps(stored))
    with pytest.raises(UserError, match="config.alpha was 2.5, now 3.0"):  # the default stands in
        train.run("td3bc", str(data_file), out=tmp_path / "r", resume=True, sets=[*sets, "alpha=3", "steps=30"], progress=False)
    with pytest.raises(UserError, match="train.eval_episodes was 10, now 1"):
        train.run("td3bc", str(data_file), out=tmp_path / "r", resume=True, sets=[*sets, "steps=30"], progress=False)
    train.run("td3bc", str(data_file), out=tmp_path / "r", resume=True, sets=[*sets[:-1], "steps=30"], progress=False)
    summary, record = engine.evaluate_run(tmp_path / "r", episodes=1)
    assert summary["step"] == 30 and record["algo"] == "td3bc" and record["config"]["alpha"] == 2.5
    assert os.path.exists(tmp_path / "r" / "tb" / "main")


@pytest.mark.slow
def test_a_task_without_per_task_settings_says_so(tmp_path, capsys):
    data = rollouts(200)
    save(data.replace(metadata={"env": "hopper"}), tmp_path / "no-quality.npz")
    sets = ["hidden=8", "vae_hidden=8", "vae_steps=0", "batch_size=32", "steps=1", "eval_every=1000", "eval_episodes=1"]
    train.run("spot", str(tmp_path / "no-quality.npz"), out=tmp_path / "run", sets=sets, progress=False)
    assert "note: spot has no per-task settings for hopper/unknown quality" in capsys.readouterr().err


def _state_bytes(run_dir, phase):
    raw = serialization.msgpack_restore((run_dir / "checkpoints" / f"{phase}.ckpt").read_bytes())
    return serialization.msgpack_serialize(raw["state"])


@pytest.mark.slow
def test_a_finished_pretraining_phase_is_reused_bit_for_bit(tmp_path, data_file, monkeypatch, capsys):
    """SPOT publishes its behavior CVAE; BOSA on the same rows and seed copies it and ends exactly
    where a BOSA run that recomputes everything ends. Other code reuses nothing."""
    tiny = ["hidden=16,16", "vae_hidden=16", "vae_steps=100", "vae_batch_size=32", "batch_size=32", "steps=100", "chunk=50", "eval_every=1000", "eval_episodes=1"]  # fmt: skip
    bosa_sets = [*tiny, "transition_steps=50", "ensemble=2", "filter_chunk=256"]
    run = lambda algo, name, sets, **kw: train.run(algo, str(data_file), out=tmp_path / name, sets=sets, progress=False, **kw)
    result = lambda name: json.loads((tmp_path / name / "result.json").read_text())
    run("spot", "spot", tiny)
    assert "note:" not in capsys.readouterr().err  # hopper/medium: λ from SPOT's table
    run("bosa", "bosa", bosa_sets)
    run("bosa", "fresh", bosa_sets, reuse_phases=False)
    assert result("spot")["reused_phases"] == [] and result("fresh")["reused_phases"] == []
    assert result("bosa")["reused_phases"] == ["behavior"]
    assert _state_bytes(tmp_path / "bosa", "behavior") == _state_bytes(tmp_path / "spot", "behavior")
    for phase in ("behavior", "transition", "main"):
        assert _state_bytes(tmp_path / "bosa", phase) == _state_bytes(tmp_path / "fresh", phase)
    assert _rows(tmp_path / "bosa" / "metrics-behavior.csv") == _rows(tmp_path / "spot" / "metrics-behavior.csv")

    run("bosa", "fixed-lambda", [*bosa_sets, "lam_lr=0"])  # another main phase: both pre-trainings copied
    assert result("fixed-lambda")["reused_phases"] == ["behavior", "transition"]
    with np.load(tmp_path / "fixed-lambda" / "columns-transition.npz") as a, np.load(tmp_path / "fresh" / "columns-transition.npz") as b:
        np.testing.assert_array_equal(a["transition_logp"], b["transition_logp"])
    run("bosa", "fixed-lambda", [*bosa_sets, "lam_lr=0", "steps=150"], resume=True)  # extended: still reports the copies
    assert result("fixed-lambda")["reused_phases"] == ["behavior", "transition"]
    run("bosa", "other-filter", [*bosa_sets, "filter_samples=3"])  # the transition phase's finish differs
    assert result("other-filter")["reused_phases"] == ["behavior"]
    run("spot", "other-chunk", [*tiny, "chunk=25"])  # other random keys
    assert result("other-chunk")["reused_phases"] == []

    monkeypatch.setattr(phase_code, "installed_hash", lambda modules=(): f"changed code {modules}")
    run("spot", "spot-new-code", tiny)
    assert result("spot-new-code")["reused_phases"] == []


def test_an_update_that_computes_no_metric_diverges_a_skipped_metric_does_not():
    """NaN marks a metric an update skipped (TD3's delayed actor); an update whose every metric is
    NaN (empty batches, a NaN loss with finite parameters) computed nothing."""
    sample, data, key = engine.Sampler(0, 10, 10, 10, 4), {"x": jnp.zeros(10)}, jax.random.PRNGKey(0)
    nothing = lambda state, batch, key: (state, {"critic_loss": batch["x"][:0].mean(), "actor_loss": jnp.nan})
    delayed = lambda state, batch, key: (state + 1, {"critic_loss": state, "actor_loss": jnp.where(state % 2 == 1, state, jnp.nan)})
    assert not bool(engine.chunk_fn(nothing, sample)(jnp.zeros(()), data, key, 5)[2])
    for length in (1, 5):  # a 1-step chunk may hold only a skipped actor step
        assert bool(engine.chunk_fn(delayed, sample)(jnp.zeros(()), data, key, length)[2])


@pytest.mark.slow
def test_extending_a_run_that_ended_inside_a_chunk_matches_the_longer_run(tmp_path, data_file):
    sets = ["hidden=8", "batch_size=16", "chunk=10", "eval_every=0", "eval_episodes=1"]
    run = lambda name, steps, **kw: train.run("bc", str(data_file), out=tmp_path / name, sets=[*sets, f"steps={steps}"], progress=False, reuse_phases=False, **kw)
    run("extended", 15)  # stops 5 updates into chunk 1, whose key the extension continues
    run("extended", 25, resume=True)
    run("straight", 25)
    assert _state_bytes(tmp_path / "extended", "main") == _state_bytes(tmp_path / "straight", "main")


@pytest.mark.slow
def test_an_ensemble_stops_when_its_held_out_loss_stops_improving_and_stays_stopped(tmp_path, data_file):
    """BOSA's transition ensemble with a patience ends before its cap once the held-out rows'
    log-likelihood has not risen 0.01 nats in that many steps; resuming trains it no further; the
    run's result and the plan say what it did."""
    tiny = ["hidden=16,16", "vae_hidden=16", "vae_steps=50", "vae_batch_size=32", "batch_size=32", "steps=50", "chunk=50", "eval_every=1000", "eval_episodes=1"]  # fmt: skip
    sets = [*tiny, "transition_steps=20000", "ensemble=2", "filter_chunk=256", "transition_holdout=0.2", "transition_patience=200", "vae_lr=0.01"]
    out = tmp_path / "bosa"
    train.run("bosa", str(data_file), out=out, sets=sets, progress=False, reuse_phases=False)
    logged = _rows(out / "metrics-transition.csv")
    held = [float(r["holdout_nll"]) for r in logged]
    stopped = int(logged[-1]["step"])
    assert 200 <= stopped < 20000 and all(np.isfinite(held))
    steps = np.array([int(r["step"]) for r in logged])
    window = steps > stopped - 200  # the last 200 steps bettered the best before them by under 0.01 nats
    assert window.sum() >= 4 and min(np.array(held)[window]) >= min(np.array(held)[~window]) - 0.01
    assert api.EarlyStop("holdout_nll", 200, 0.01).stop_step([(int(r["step"]), h) for r, h in zip(logged, held)]) == stopped
    result = json.loads((out / "result.json").read_text())
    assert result["phase_steps"] == {"behavior": 50, "transition": stopped, "main": 50}
    before = _state_bytes(out, "transition")
    train.run("bosa", str(data_file), out=out, sets=[*sets, "steps=100"], resume=True, progress=False, reuse_phases=False)
    assert _state_bytes(out, "transition") == before and int(_rows(out / "metrics-transition.csv")[-1]["step"]) == stopped

    algo = algos.get("bosa")
    config, train_cfg = engine.resolve(algo, sets, "hopper", "medium", None, "paper")
    phases = {i.name: i for i in plan.make(algo, config, train_cfg, None, [], 1000, {}) if i.kind == "phase"}
    assert phases["transition"].unit == "updates max" and phases["behavior"].unit == "updates"
    with pytest.raises(ValueError, match="held-out fraction"):
        common.cvae_phase("behavior", 10, ("observations",), "actions", patience=5)
