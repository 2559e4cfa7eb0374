"""Atomic writes: a failed write leaves the previous file untouched and no temporary files behind."""

import os
import stat

import pytest

from sg.core.io import atomic_output, atomic_write_text


def test_a_failed_write_keeps_the_previous_file(tmp_path):
    path = tmp_path / "results.json"
    atomic_write_text(path, "first\n")
    with pytest.raises(RuntimeError):
        with atomic_output(path) as tmp:
            tmp.write_text("half of the second")
            raise RuntimeError("crash mid-write")
    assert path.read_text() == "first\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.json"]


def test_finished_files_get_ordinary_permissions(tmp_path):
    umask = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(umask)
    mode = stat.S_IMODE((tmp_path / "a.txt").stat().st_mode)
    assert mode & 0o044, f"readable only by the owner: {oct(mode)}"


def test_the_suffix_is_kept_for_writers_that_need_an_extension(tmp_path):
    with atomic_output(tmp_path / "w.npz", suffix=".tmp.npz") as tmp:
        assert tmp.name.endswith(".tmp.npz") and tmp.parent == tmp_path
        tmp.write_bytes(b"data")
    assert (tmp_path / "w.npz").read_bytes() == b"data"
