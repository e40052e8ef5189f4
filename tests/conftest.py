"""Session-wide test settings."""

import pytest


@pytest.fixture(autouse=True, scope="session")
def _compile_cache_in_tmp(tmp_path_factory):
    """`qran run` and `qran reproduce` cache compiled programs by default; the tests' go to a
    temporary directory, not the user's ~/.cache."""
    mp = pytest.MonkeyPatch()
    mp.setenv("QRAN_COMPILE_CACHE", str(tmp_path_factory.mktemp("jax-cache")))
    yield
    mp.undo()
