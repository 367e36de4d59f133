import os
import stat

import pytest

from gen.formats.fileio import atomic_write_bytes, ensure_writable_dir


def test_atomic_writes_get_the_usual_permissions_not_mkstemps_0600(tmp_path):
    from codebook.descriptors import make_descriptor, save_descriptor
    from gen.formats.fileio import atomic_write_bytes
    old = os.umask(0o022)
    try:
        atomic_write_bytes(tmp_path / "a.json", b"{}")
        save_descriptor(make_descriptor("cae", 32), tmp_path / "w.safetensors")
    finally:
        os.umask(old)
    for name in ("a.json", "w.safetensors"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o644, name


def test_a_failed_atomic_write_keeps_the_old_file_and_leaves_no_temp_file(tmp_path):
    target = tmp_path / "record.json"
    atomic_write_bytes(target, b"old")

    with pytest.raises(TypeError):   # the write fails after the temp file exists (as a full disk would)
        atomic_write_bytes(target, "not bytes")
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["record.json"]


def test_ensure_writable_dir_names_the_folder(tmp_path):
    assert ensure_writable_dir(str(tmp_path / "a" / "b")) == str(tmp_path / "a" / "b")
    assert (tmp_path / "a" / "b").is_dir() and not any((tmp_path / "a" / "b").iterdir())
    blocker = tmp_path / "file"
    blocker.write_bytes(b"")
    with pytest.raises(PermissionError, match=r"output folder .*file/sub cannot be created.*--out"):
        ensure_writable_dir(str(blocker / "sub"))
