import pytest


@pytest.fixture(scope="session", autouse=True)
def _session_reuse_store(tmp_path_factory):
    """Module- and session-scoped fixtures (which train before any test's own store is set) publish
    into a store of this pytest run, never into the user's `$BOSA_DATA/pretrained`."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("BOSA_REUSE_DIR", str(tmp_path_factory.mktemp("reuse-session")))
        yield


@pytest.fixture(autouse=True)
def _own_reuse_store(tmp_path, monkeypatch):
    """Each test gets an empty store of reusable pre-training phases (`bosa.reuse`), so no test
    copies a phase another test (or an earlier pytest run) computed."""
    monkeypatch.setenv("BOSA_REUSE_DIR", str(tmp_path / "reuse"))
