"""Session-wide test settings."""

import pytest

import qran_jax  # noqa: F401 (its XLA:CPU instruction-set cap must precede any JAX computation)


@pytest.fixture(autouse=True, scope="session")
def _compile_cache_in_tmp(tmp_path_factory):
    """`qran run` and `qran reproduce` cache compiled programs by default; the tests' go to a
    temporary directory, not the user's ~/.cache."""
    mp = pytest.MonkeyPatch()
    mp.setenv("QRAN_COMPILE_CACHE", str(tmp_path_factory.mktemp("jax-cache")))
    yield
    mp.undo()
