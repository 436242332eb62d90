"""course.data.files: outputs written whole, and a failed write names its file."""

from __future__ import annotations

import pytest

from course.data.files import naming, replace_folder, temporary_path, write_atomically, write_file


def full_disk(file):
    file.write_bytes(b"half")
    raise OSError(28, "No space left on device")


def test_a_failed_write_names_its_file_and_keeps_the_old_one(tmp_path):
    path = write_file(tmp_path / "metrics.json", "old\n")
    with pytest.raises(OSError, match=rf"^cannot write {path}: No space left on device$"):
        write_atomically(path, full_disk)
    assert path.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]  # no temporary left


def test_write_atomically_takes_text_bytes_or_a_writer(tmp_path):
    assert write_atomically(tmp_path / "a.txt", "text\n").read_text() == "text\n"
    assert write_atomically(tmp_path / "b.bin", b"\x00\x01").read_bytes() == b"\x00\x01"
    written = write_atomically(tmp_path / "c.txt", lambda file: file.write_text("made"))
    assert written.read_text() == "made"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.bin", "c.txt"]


def test_temporary_names_are_the_processs_own(tmp_path):
    path = tmp_path / "camera.json"
    first, second = temporary_path(path), temporary_path(path)
    assert first != second and first.parent == tmp_path
    assert first.name.startswith("camera.json.") and first.name.endswith(".tmp")


def test_naming_names_the_file_of_another_writer(tmp_path):
    with pytest.raises(OSError, match=r"^cannot write .*orbit\.gif: Read-only file system$"):
        with naming(tmp_path / "orbit.gif"):
            raise OSError(30, "Read-only file system")


def test_replace_folder_puts_the_new_folder_in_place_whole(tmp_path):
    old = tmp_path / "test"
    old.mkdir()
    (old / "r_0.png").write_text("old")
    (old / "r_9.png").write_text("only in the old")
    staged = temporary_path(old)
    staged.mkdir()
    (staged / "r_0.png").write_text("new")
    replace_folder(staged, old)
    assert {p.name: p.read_text() for p in old.iterdir()} == {"r_0.png": "new"}
    assert [p.name for p in tmp_path.iterdir()] == ["test"]
