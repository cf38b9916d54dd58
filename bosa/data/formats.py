"""Dataset files: D4RL HDF5, Minari local datasets and ``.npz``, all round-tripping bit-exactly.

`load(target)` and `save(dataset, target)` pick the format from `target`:

* ``*.hdf5`` / ``*.h5`` -- D4RL HDF5: top-level datasets with D4RL's exact keys
  (``observations, actions, rewards, next_observations, terminals, timeouts``),
  our ``domain`` labels as a top-level ``domain`` dataset, our metadata as JSON
  in the root attribute ``metadata``. Other groups (D4RL's ``infos/...``,
  ``metadata/...``) are ignored on read, except that scalar entries of a
  ``metadata/`` group become ``metadata["d4rl"]`` when there is no JSON.
* ``*.npz`` -- ``np.savez`` of the arrays plus ``metadata``, a 0-d JSON string
  array; read with ``allow_pickle=False``.
* anything else -- a Minari dataset, read and written through ``minari``. A
  *path* (absolute, starting with ``.`` or ``~``, or already existing) names
  the dataset directory (the one holding ``data/``); otherwise the string is a
  Minari id ``[namespace/]name-v<N>`` (e.g. ``bosa/hopper-medium-v0``) under
  ``$MINARI_DATASETS_PATH`` (default ``~/.minari/datasets``), as
  ``minari.load_dataset`` resolves it. A new dataset's id is its id, or for a
  path the directory name, which must end in ``-v<N>``. Minari datasets are
  never overwritten. Minari stores an episode's T+1 observations, so we cut
  episodes at terminals, timeouts, domain changes and wherever
  ``next_observations[i]`` is not bitwise ``observations[i+1]``; every next
  observation is then stored exactly. Domain labels go in each episode's
  ``infos["bosa_domain"]``, our metadata (JSON) in the dataset metadata key
  ``bosa_metadata``.

Every write goes to a temporary name in the destination's directory and is
renamed into place only when complete, so a failure leaves no partial output.

Files without ``timeouts`` and/or ``next_observations`` are completed by
`complete` (see there). We use ``metadata["env"]``, when it names a bosa env
variant, to record the env in a written Minari dataset.
"""

from __future__ import annotations

import json
import os
import shutil
import warnings
import zipfile
from contextlib import contextmanager
from pathlib import Path

import h5py
import numpy as np

from bosa import atomic, files
from bosa.data.dataset import FIELDS, Dataset
from bosa.data.validate import check
from bosa.errors import UserError

KEYS = (*FIELDS, "domain")
HDF5_SUFFIXES, NPZ_SUFFIXES = (".hdf5", ".h5"), (".npz",)
MINARI_METADATA_KEY, MINARI_DOMAIN_KEY = "bosa_metadata", "bosa_domain"


def detect(target: str | os.PathLike) -> str:
    """'hdf5', 'npz' or 'minari', from the extension."""
    suffix = Path(str(target)).suffix.lower()
    return "hdf5" if suffix in HDF5_SUFFIXES else "npz" if suffix in NPZ_SUFFIXES else "minari"


def load(target: str | os.PathLike, variant: str | None = None, max_episode_steps: int | None = None) -> Dataset:
    """Read, complete and validate a dataset; raises `ValidationError` listing every problem."""
    arrays, metadata = _READERS[detect(target)](target)
    arrays, notes = complete(arrays, max_episode_steps)
    check(arrays, variant, source=str(target), metadata=metadata)
    if notes:
        metadata = {**metadata, "completed": notes}
    return Dataset(**{k: arrays[k] for k in FIELDS}, domain=arrays.get("domain"), metadata=metadata)


def save(dataset: Dataset, target: str | os.PathLike) -> None:
    """Write `dataset` to `target` atomically, in the format `detect` picks."""
    fmt = detect(target)
    dest = _minari_location(target)[0] if fmt == "minari" else Path(target)
    files.sweep_staging(dest.parent)  # what a killed writer left
    _check_room(dataset, dest)
    _WRITERS[fmt](dataset, target)


def _check_room(dataset: Dataset, dest: Path) -> None:
    """Refuse a write the disk has no room for: HDF5 and Minari crash the process on a full disk
    (leaving their temp files behind). Every format stores the arrays uncompressed, plus headers."""
    need = int(1.1 * sum(v.nbytes for v in dataset.arrays().values())) + 2**20
    folder = next(p for p in (dest.parent, *dest.parent.parents) if p.exists())
    files.need_writable(folder, dest)
    free = shutil.disk_usage(folder).free
    if need > free:
        raise UserError(f"{dest}: needs about {need / 1e6:.1f} MB but {folder} has {free / 1e6:.1f} MB free")


# --- completing files without timeouts / next_observations -----------------------------------


def complete(arrays: dict, max_episode_steps: int | None = None) -> tuple[dict, dict]:
    """Fill in missing `timeouts` and `next_observations` from trajectory boundaries.

    Episodes end at `terminals` and at `timeouts`. Without `timeouts` they are
    inferred: where `next_observations[i]` is not `observations[i+1]` (if given),
    else every `max_episode_steps` steps after a terminal (if given; D4RL's
    `qlearning_dataset` rule), else only at terminals; the last row always ends
    an episode, as a timeout unless it is terminal. Without
    `next_observations`, next_obs[i] = obs[i+1] within an episode; a terminal
    row is kept with next_obs[i] = obs[i] (a placeholder the TD target masks
    with 1 - terminal; D4RL would take the next episode's first state); a row
    ending an episode without a terminal has no successor and is dropped, and
    the row before it becomes the timeout. Returns the arrays and notes of
    what was done ({} if nothing was missing or the arrays are too malformed
    to complete, which validation then reports).
    """
    has_next, has_timeouts = "next_observations" in arrays, "timeouts" in arrays
    obs, terminals = arrays.get("observations"), arrays.get("terminals")
    if has_next and has_timeouts or obs is None or terminals is None or np.ndim(obs) != 2:
        return arrays, {}
    n = len(obs)
    if n == 0 or any(np.ndim(v) == 0 or len(v) != n for v in arrays.values()):
        return arrays, {}
    if has_next and np.shape(arrays["next_observations"]) != np.shape(obs):
        return arrays, {}

    terminals = np.asarray(terminals).astype(bool)
    notes = {}
    if has_timeouts:
        timeouts = np.asarray(arrays["timeouts"]).astype(bool)
    elif has_next:
        timeouts = np.append(_breaks(arrays["next_observations"][:-1], obs[1:]), True)
        notes["timeouts"] = "inferred where next_observations[i] != observations[i+1]"
    elif max_episode_steps:
        idx = np.arange(n)
        start = np.maximum.accumulate(np.where(np.r_[True, terminals[:-1]], idx, 0))
        timeouts = (idx - start + 1) % max_episode_steps == 0
        notes["timeouts"] = f"inferred every {max_episode_steps} steps after a terminal"
    else:
        timeouts = np.zeros(n, bool)
        notes["timeouts"] = "none inferred: episodes end only at terminals"
    timeouts = timeouts & ~terminals
    timeouts[-1] |= not terminals[-1]
    out = {**arrays, "timeouts": timeouts}
    if not has_next:
        obs = np.asarray(obs)
        nxt = np.where(terminals[:, None], obs, np.roll(obs, -1, axis=0))
        keep = ~timeouts
        new_timeouts = np.r_[timeouts[1:] & ~(terminals | timeouts)[:-1], False]
        out = {k: np.asarray(v)[keep] for k, v in out.items()}
        out.update(next_observations=nxt[keep], timeouts=new_timeouts[keep])
        notes["next_observations"] = (
            "observations[i+1] within episodes; terminal rows: observations[i]; "
            f"dropped {int((~keep).sum())} episode-final non-terminal rows"
        )
    return out, notes


def _breaks(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rows where float32 `a` and `b` differ bitwise (so -0.0 != 0.0 and NaN == NaN)."""
    bits = [np.ascontiguousarray(x, dtype=np.float32).view(np.uint32) for x in (a, b)]
    return (bits[0] != bits[1]).any(axis=1)


# --- atomic writes ---------------------------------------------------------------------------


@contextmanager
def _atomic_file(path: Path):
    """Yield a temp path beside `path`; rename it over `path` only if the block succeeds."""
    if path.is_dir():
        raise UserError(f"{path}: is a folder; name the file to write")
    with _named(path), atomic.replacing(path) as tmp:
        yield str(tmp)


@contextmanager
def _named(path: Path):
    """An OSError in the block names `path`, what the user asked to write, not a temp file beside it."""
    try:
        yield
    except OSError as err:
        raise OSError(err.errno, err.strerror or str(err), str(path)) from None


def _to_json(metadata: dict) -> str:
    def plain(x):
        if isinstance(x, (np.generic, np.ndarray)):
            return x.tolist()
        if isinstance(x, (Path, set)):
            return str(x) if isinstance(x, Path) else sorted(x)
        raise TypeError(f"metadata value of type {type(x).__name__} is not JSON serializable")

    return json.dumps(metadata, default=plain)


def _plain(x):
    """An HDF5 scalar as a JSON-able Python value."""
    x = x.item() if isinstance(x, np.generic) else x
    return x.decode(errors="replace") if isinstance(x, bytes) else x


def _need_file(path: Path) -> None:
    if not path.is_file():
        raise UserError(f"{path}: {files.not_a_file(path)}")


# --- D4RL HDF5 -------------------------------------------------------------------------------


def _read_hdf5(target) -> tuple[dict, dict]:
    path = Path(target)
    _need_file(path)
    try:
        with h5py.File(path, "r") as f:
            arrays = {k: f[k][()] for k in KEYS if isinstance(f.get(k), h5py.Dataset)}
            if "metadata" in f.attrs:
                return arrays, _json_attribute(path, f.attrs["metadata"])
            group = f.get("metadata")
            found = _d4rl_metadata(group) if isinstance(group, h5py.Group) else {}
    except (OSError, json.JSONDecodeError) as err:
        raise UserError(f"{path}: not a readable D4RL HDF5 file ({err})") from None
    return arrays, {"d4rl": found} if found else {}


def _json_attribute(path: Path, value) -> dict:
    """The root attribute `metadata`: a JSON string (bytes too), not a number or an array."""
    if not isinstance(value, (str, bytes)):
        raise UserError(f"{path}: the root attribute 'metadata' should be a JSON string, got {type(value).__name__}")
    return json.loads(value)


def _d4rl_metadata(group: h5py.Group) -> dict:
    """Scalar attributes and datasets of D4RL's `metadata/` group (policy weights are skipped)."""
    found = {k: _plain(v) for k, v in group.attrs.items() if np.ndim(v) == 0}

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset) and obj.shape == ():
            found[name] = _plain(obj[()])

    group.visititems(visit)
    return found


def _write_hdf5(dataset: Dataset, target) -> None:
    with _atomic_file(Path(target)) as tmp, h5py.File(tmp, "w") as f:
        for k, v in dataset.arrays().items():
            f.create_dataset(k, data=v)
        f.attrs["metadata"] = _to_json(dataset.metadata)


# --- .npz ------------------------------------------------------------------------------------


def _read_npz(target) -> tuple[dict, dict]:
    path = Path(target)
    _need_file(path)
    if not zipfile.is_zipfile(path):  # np.load would try it as a pickle and suggest loading it unsafely
        raise UserError(f"{path}: not a valid .npz file (an .npz is a zip archive of arrays)")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in KEYS if k in z.files}
            metadata = json.loads(str(z["metadata"])) if "metadata" in z.files else {}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        why = "it holds Python objects, which bosa never unpickles" if "pickle" in str(err) else err
        raise UserError(f"{path}: not a valid .npz file ({why})") from None
    return arrays, metadata


def _write_npz(dataset: Dataset, target) -> None:
    with _atomic_file(Path(target)) as tmp, open(tmp, "wb") as f:
        np.savez(f, **dataset.arrays(), metadata=np.array(_to_json(dataset.metadata)))


# --- Minari ----------------------------------------------------------------------------------


def _minari_location(target) -> tuple[Path, str | None]:
    """(dataset directory, id to create it under) of a Minari path or id; see module doc."""
    from minari.storage.datasets_root_dir import get_dataset_path

    s = str(target)
    if isinstance(target, os.PathLike) or s.startswith((".", "/", "~")) or os.path.exists(s):
        root = Path(s).expanduser().absolute()  # minari mis-joins relative paths
        if root.name == "data" and (root / "metadata.json").is_file():
            root = root.parent
        return root, None
    _check_minari_id(s)
    return get_dataset_path(s), s


def _check_minari_id(dataset_id: str) -> None:
    from minari.dataset.minari_dataset import DATASET_ID_RE

    m = DATASET_ID_RE.fullmatch(dataset_id)
    if not m or m["version"] is None:
        raise UserError(
            f"'{dataset_id}' is not a dataset file (.hdf5, .h5, .npz), a Minari dataset path, "
            "or a Minari id [namespace/]name-v<N> (e.g. bosa/hopper-medium-v0)"
        )


def _read_minari(target) -> tuple[dict, dict]:
    import gymnasium as gym
    import minari

    root, _ = _minari_location(target)
    if not (root / "data" / "metadata.json").is_file():
        raise UserError(f"{target}: no Minari dataset at {root}")
    try:  # ImportError: the arrow format without pyarrow; KeyError: fewer episodes than total_episodes says
        mds = minari.MinariDataset(root / "data")
        raw = mds.storage.metadata
        episodes = list(mds.iterate_episodes())
    except (OSError, ValueError, KeyError, ImportError) as err:
        raise UserError(f"{target}: not a readable Minari dataset ({err})") from None
    spaces = (mds.observation_space, mds.action_space)
    if not all(isinstance(s, gym.spaces.Box) and len(s.shape) == 1 for s in spaces):
        raise UserError(f"{target}: only flat Box observation and action spaces are supported")

    def cat(parts, shape=()):
        return np.concatenate(parts) if parts else np.zeros((0, *shape), np.float32)

    obs_dim, act_dim = spaces[0].shape[0], spaces[1].shape[0]
    arrays = {
        "observations": cat([ep.observations[:-1] for ep in episodes], (obs_dim,)),
        "next_observations": cat([ep.observations[1:] for ep in episodes], (obs_dim,)),
        "actions": cat([ep.actions for ep in episodes], (act_dim,)),
        "rewards": cat([ep.rewards for ep in episodes]),
        "terminals": cat([ep.terminations for ep in episodes]),
        "timeouts": cat([ep.truncations for ep in episodes]),
    }
    if episodes and all(MINARI_DOMAIN_KEY in (ep.infos or {}) for ep in episodes):
        arrays["domain"] = cat([ep.infos[MINARI_DOMAIN_KEY][1:] for ep in episodes])
    if MINARI_METADATA_KEY in raw:
        try:
            return arrays, json.loads(raw[MINARI_METADATA_KEY])
        except (TypeError, ValueError) as err:
            raise UserError(f"{target}: its '{MINARI_METADATA_KEY}' is not JSON ({err})") from None
    keys = ("dataset_id", "algorithm_name", "description", "minari_version")
    found = {k: raw[k] for k in keys if isinstance(raw.get(k), str)}
    if mds.env_spec is not None:
        found["env_id"] = mds.env_spec.id
    return arrays, {"minari": found}


def _minari_episodes(dataset: Dataset) -> list:
    """Episode buffers, cut so that every next observation is stored exactly (module doc)."""
    from minari.data_collector import EpisodeBuffer

    d, n = dataset, len(dataset)
    if n == 0:
        return []
    cut = d.terminals | d.timeouts
    cut[:-1] |= _breaks(d.next_observations[:-1], d.observations[1:])
    if d.domain is not None:
        cut[:-1] |= d.domain[:-1] != d.domain[1:]
    cut[-1] = True
    ends = np.flatnonzero(cut) + 1
    episodes = []
    for a, b in zip(np.r_[0, ends[:-1]], ends):
        infos = None if d.domain is None else {MINARI_DOMAIN_KEY: np.full(b - a + 1, d.domain[a], np.int8)}
        episodes.append(
            EpisodeBuffer(
                observations=np.concatenate([d.observations[a:b], d.next_observations[b - 1 : b]]),
                actions=d.actions[a:b],
                rewards=d.rewards[a:b],
                terminations=d.terminals[a:b],
                truncations=d.timeouts[a:b],
                infos=infos,
            )
        )
    return episodes


def _env_spec(dataset: Dataset):
    """The gymnasium spec of `metadata['env']` if it is a bosa variant with the dataset's dims."""
    import gymnasium as gym

    import bosa.envs  # noqa: F401  (registers bosa/Shifted-v0)

    variant = dataset.metadata.get("env")
    if not isinstance(variant, str):
        return None
    try:
        env = gym.make("bosa/Shifted-v0", variant=variant)
    except UserError:
        return None
    spec, dims = env.spec, (env.observation_space.shape, env.action_space.shape)
    env.close()
    return spec if dims == ((dataset.obs_dim,), (dataset.act_dim,)) else None


@contextmanager
def _minari_root(root: Path):
    """Point minari at `root` for the duration of the block."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def _write_minari(dataset: Dataset, target) -> None:
    import gymnasium as gym
    import minari

    root, dataset_id = _minari_location(target)
    dataset_id = dataset_id or root.name
    _check_minari_id(dataset_id)
    if root.exists():
        raise UserError(f"{root} already exists; Minari datasets are not overwritten (delete it first)")
    spec = _env_spec(dataset)
    low, high = (-1.0, 1.0)
    if spec is not None:
        env = gym.make(spec)
        low, high = env.action_space.low, env.action_space.high
        env.close()
    obs_space = gym.spaces.Box(-np.inf, np.inf, (dataset.obs_dim,), np.float32)
    act_space = gym.spaces.Box(low, high, (dataset.act_dim,), np.float32)

    with _named(root):
        root.parent.mkdir(parents=True, exist_ok=True)
        staging = root.parent / files.staging_name(root.name)
        staging.mkdir()
        try:
            with _minari_root(staging), warnings.catch_warnings():
                warnings.simplefilter("ignore")  # minari warns about every optional field left out
                mds = minari.create_dataset_from_buffers(
                    dataset_id,
                    _minari_episodes(dataset),
                    env=spec,
                    observation_space=obs_space,
                    action_space=act_space,
                    algorithm_name=str(dataset.metadata.get("policy", "unknown")),
                    description="written by bosa",
                )
                mds.storage.update_metadata({MINARI_METADATA_KEY: _to_json(dataset.metadata)})
            os.rename(staging / dataset_id, root)
        finally:
            shutil.rmtree(staging, ignore_errors=True)


_READERS = {"hdf5": _read_hdf5, "npz": _read_npz, "minari": _read_minari}
_WRITERS = {"hdf5": _write_hdf5, "npz": _write_npz, "minari": _write_minari}
