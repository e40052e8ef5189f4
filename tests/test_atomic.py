import os
import stat

import pytest

from qran_jax.run.atomic import atomic_dir, atomic_file


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def test_atomic_file_replaces_with_a_plain_files_mode(tmp_path, umask_022):
    path = tmp_path / "fig.png"
    path.write_text("old")
    with atomic_file(path) as tmp:
        assert tmp.endswith(".png") and path.read_text() == "old"
        with open(tmp, "w") as f:
            f.write("new")
    assert path.read_text() == "new" and mode(path) == 0o644
    assert [p.name for p in tmp_path.iterdir()] == ["fig.png"]


def test_atomic_file_keeps_the_old_file_when_the_writer_fails(tmp_path):
    path = tmp_path / "fig.png"
    path.write_text("old")
    with pytest.raises(RuntimeError), atomic_file(path) as tmp:
        with open(tmp, "w") as f:
            f.write("half")
        raise RuntimeError("interrupted")
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["fig.png"]


def test_atomic_dir_gets_a_plain_directorys_mode(tmp_path, umask_022):
    with atomic_dir(tmp_path / "run", force=False) as tmp:
        (tmp / "summary.json").write_text("{}")
    assert mode(tmp_path / "run") == 0o755
    assert (tmp_path / "run" / "summary.json").read_text() == "{}"
