"""The training engine: every algorithm and phase as jitted `lax.scan` chunks, resumable runs.

    config    TrainConfig and `--set key=value` resolution
    chunk     device data, the batch sampler, one-call init, the jitted chunk, phase keys
    loop      the phases of a run: restore, reuse, train, evaluate, checkpoint
    rundir    config.json, CSV logs, resume checks, wall time
    plan      a run's plan before any work: datasets to build, phases, estimated wall time
    fields    every --set key with its type, default and meaning (`--show-config`)
    restore   loading a run back (`bosa eval`)
    reuse     finished pre-training phases shared across runs, keyed by what they compute with

The contract an algorithm fulfils is `bosa.algos.api`; docs/engine.md describes both.
"""

from bosa.engine.chunk import Sampler, chunk_fn, device_data, init_state, make_spec, phase_key, sampler
from bosa.engine.config import TrainConfig, check_seed, from_dict, resolve, validate
from bosa.engine.loop import TrainingDiverged, train
from bosa.engine.restore import evaluate_run, load_run, templates
from bosa.engine.rundir import CsvLog

__all__ = [
    "CsvLog",
    "Sampler",
    "TrainConfig",
    "TrainingDiverged",
    "check_seed",
    "chunk_fn",
    "device_data",
    "evaluate_run",
    "from_dict",
    "init_state",
    "load_run",
    "make_spec",
    "phase_key",
    "resolve",
    "sampler",
    "templates",
    "train",
    "validate",
]
