import gc

import pytest

import bosa  # noqa: F401  (first: it picks headless rendering, MUJOCO_GL=egl, before any test imports mujoco)
import jax


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_programs():
    """XLA maps about three memory regions per compiled program and keeps them while its caches
    hold the program. One process running the whole suite would pass the kernel's
    vm.max_map_count (65,530 by default) and segfault, so each module's programs are released
    when it ends."""
    yield
    jax.clear_caches()
    gc.collect()


@pytest.fixture(scope="session", autouse=True)
def _session_reuse_store(tmp_path_factory):
    """Module- and session-scoped fixtures (which train before any test's own store is set) publish
    into a store of this pytest run, never into the user's `$BOSA_DATA/pretrained`; the rates
    runs measure (`bosa.rates`) go to this pytest run's file too."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("BOSA_REUSE_DIR", str(tmp_path_factory.mktemp("reuse-session")))
        patch.setenv("BOSA_RATES", str(tmp_path_factory.mktemp("rates") / "rates.json"))
        yield


@pytest.fixture(autouse=True)
def _own_reuse_store(tmp_path, monkeypatch):
    """Each test gets an empty store of reusable pre-training phases (`bosa.engine.reuse`), so no test
    copies a phase another test (or an earlier pytest run) computed."""
    monkeypatch.setenv("BOSA_REUSE_DIR", str(tmp_path / "reuse"))
