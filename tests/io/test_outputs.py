"""Output folders hold one whole run or none, and never lose a user's files."""

from __future__ import annotations

import os
import stat

import pytest

from broccoli_jax.io.outputs import MANIFEST, OutputFolder, check_output_folder, written_by_us


def _run(out, files, **kw):
    folder = OutputFolder(out, **kw)
    with folder as tmp:
        for name, text in files.items():
            (tmp / name).write_text(text)
    return folder


def test_a_new_folder_gets_the_files_a_manifest_and_the_users_umask(tmp_path):
    old = os.umask(0o022)
    try:
        _run(tmp_path / "out", {"a.txt": "1", "b.txt": "2"})
    finally:
        os.umask(old)
    out = tmp_path / "out"
    assert sorted(p.name for p in out.iterdir()) == sorted(["a.txt", "b.txt", MANIFEST])
    assert written_by_us(out) == {"a.txt", "b.txt"}
    assert stat.S_IMODE(out.stat().st_mode) == 0o755


def test_a_rerun_replaces_only_its_own_files_and_says_so(tmp_path):
    out = tmp_path / "out"
    _run(out, {"a.txt": "1", "stale.txt": "old"})
    (out / "mine.txt").write_text("the user's")
    with pytest.raises(FileExistsError, match="did not write.*mine.txt.*--overwrite"):
        _run(out, {"a.txt": "2"})
    folder = _run(out, {"a.txt": "2"}, overwrite=True)
    assert folder.replaced == ["a.txt", "stale.txt"]
    assert (out / "a.txt").read_text() == "2" and not (out / "stale.txt").exists()
    assert (out / "mine.txt").read_text() == "the user's"


def test_a_users_file_of_an_output_name_is_never_replaced(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "a.txt").write_text("the user's")
    with pytest.raises(FileExistsError, match="not written by this tool; not replaced"):
        _run(out, {"a.txt": "new", "b.txt": "new"}, overwrite=True)
    assert (out / "a.txt").read_text() == "the user's" and not (out / "b.txt").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no temporary folder left


def test_an_interrupt_leaves_the_target_as_it_was(tmp_path):
    out = tmp_path / "out"
    _run(out, {"a.txt": "1"})
    with pytest.raises(KeyboardInterrupt), OutputFolder(out) as tmp:
        (tmp / "a.txt").write_text("half")
        raise KeyboardInterrupt
    assert (out / "a.txt").read_text() == "1"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_errors_before_any_work(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(NotADirectoryError, match="not a folder"):
        check_output_folder(tmp_path / "file")
    _run(tmp_path / "seq", {"f.pcd": "x"})
    with pytest.raises(FileExistsError, match="earlier run.*--overwrite"):
        check_output_folder(tmp_path / "seq", replace_own=False)
    check_output_folder(tmp_path / "seq", replace_own=False, overwrite=True)
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        with pytest.raises(PermissionError, match="not writable"):
            check_output_folder(ro / "out")
