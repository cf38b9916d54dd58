import pytest


@pytest.fixture(autouse=True)
def _own_reuse_store(tmp_path, monkeypatch):
    """Each test gets an empty store of reusable pre-training phases (`bosa.reuse`), so no test
    copies a phase another test (or an earlier pytest run) computed."""
    monkeypatch.setenv("BOSA_REUSE_DIR", str(tmp_path / "reuse"))
