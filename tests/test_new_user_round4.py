"""Issue 31, the newcomer's fourth round: what a new user hit, each pinned by a test."""

import os
import stat

import pytest

from sb3_tdmpc_pc2 import TDMPCPC2
from sb3_tdmpc_pc2.atomic import write_atomically


@pytest.fixture
def umask():
    """``umask(mask)`` sets the process umask for the test; the old one is restored after it."""
    old = os.umask(0o022)
    os.umask(old)
    yield os.umask
    os.umask(old)


def _mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize("mask", [0o022, 0o027, 0o077], ids=oct)
def test_written_files_get_the_mode_of_a_plain_open(tmp_path, tiny_kwargs, umask, mask):
    umask(mask)
    expected = 0o666 & ~mask
    plain = tmp_path / "plain"
    plain.write_bytes(b"")
    assert _mode(plain) == expected
    write_atomically(tmp_path / "atomic.bin", lambda file: file.write(b"data"))
    assert _mode(tmp_path / "atomic.bin") == expected
    model = TDMPCPC2("Pendulum-v1", **tiny_kwargs)
    model.save(tmp_path / "model")
    model.save_replay_buffer(tmp_path / "buffer")
    assert _mode(tmp_path / "model.zip") == expected and _mode(tmp_path / "buffer.pkl") == expected
    assert sorted(p.name for p in tmp_path.iterdir()) == ["atomic.bin", "buffer.pkl", "model.zip", "plain"]
