"""write_atomically: the target holds the old content or the new one, and no temporary file stays behind."""

import pickle

import pytest

from sb3_tdmpc_pc2.atomic import write_atomically


def test_writes_the_file_and_creates_its_folder(tmp_path):
    path = tmp_path / "new" / "folder" / "data.pkl"
    write_atomically(path, lambda file: pickle.dump({"a": 1}, file))
    assert pickle.loads(path.read_bytes()) == {"a": 1}
    write_atomically(path, lambda file: file.write(b"replaced"))
    assert path.read_bytes() == b"replaced"
    assert [p.name for p in path.parent.iterdir()] == ["data.pkl"]


def test_a_failed_write_keeps_the_old_file_and_removes_the_temporary(tmp_path):
    path = tmp_path / "model.zip"
    path.write_bytes(b"old")
    seen = []

    def fail(file):
        seen.extend(p.name for p in tmp_path.iterdir() if p.name != "model.zip")  # the temporary being written
        file.write(b"partial")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_atomically(path, fail)
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["model.zip"]
    assert len(seen) == 1 and seen[0].startswith(".model.zip.") and seen[0].endswith(".tmp")  # beside the target
