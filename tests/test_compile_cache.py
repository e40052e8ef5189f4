import jax

from qran_jax import cli
from qran_jax.run import compile_cache


def test_enable_sets_the_jax_option_and_makes_the_directory(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(jax.config, "update", lambda k, v: calls.append((k, v)))
    path = compile_cache.enable(tmp_path / "cc")
    assert calls == [("jax_compilation_cache_dir", str(tmp_path / "cc"))] and path.is_dir()


def test_default_dir_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("QRAN_COMPILE_CACHE", str(tmp_path / "env"))
    assert compile_cache.default_dir() == tmp_path / "env"
    monkeypatch.delenv("QRAN_COMPILE_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compile_cache.default_dir() == tmp_path / "xdg" / "qran_jax" / "jax-cache"


def test_run_and_reproduce_take_the_cache_options(tmp_path, monkeypatch):
    enabled = []
    monkeypatch.setattr(compile_cache, "enable", lambda p: enabled.append(p) or p)
    parser = cli._parser()
    for command in (["run", "c.toml"], ["reproduce", "--out", "o"]):
        args = parser.parse_args([*command, "--compile-cache", str(tmp_path / "x")])
        assert compile_cache.from_args(args) == str(tmp_path / "x")
        assert compile_cache.from_args(parser.parse_args([*command, "--no-compile-cache"])) is None
        monkeypatch.setenv("QRAN_COMPILE_CACHE", str(tmp_path / "d"))
        assert compile_cache.from_args(parser.parse_args(command)) == tmp_path / "d"
    assert len(enabled) == 4


def test_compile_clock_counts_the_compiles_inside_it_only():
    import numpy as np

    with compile_cache.CompileClock() as clock:  # numpy inputs: no eager jnp op compiles
        jax.jit(lambda x: x * 3.0 + 1.0).lower(np.ones(7, np.float32)).compile()
        jax.jit(lambda x: x - 2.0).lower(np.ones(5, np.float32)).compile()
    assert clock.programs == 2 and clock.seconds > 0
    seen = (clock.programs, clock.seconds)
    jax.jit(lambda x: x * 5.0).lower(np.ones(3, np.float32)).compile()
    assert (clock.programs, clock.seconds) == seen


def test_compile_clock_counts_its_own_threads_compiles_only():
    import threading

    import numpy as np

    inner = {}

    def beside():
        with compile_cache.CompileClock() as clock:
            jax.jit(lambda x: x * 7.0 - 3.0).lower(np.ones(11, np.float32)).compile()
        inner["programs"] = clock.programs

    with compile_cache.CompileClock() as outer:
        thread = threading.Thread(target=beside)
        thread.start()
        thread.join()
    assert inner["programs"] == 1 and outer.programs == 0
