"""`repair` on a file whose writer was killed: plain h5py refuses it before, reads every
flushed row after; a file still being written, or not HDF5, is refused in one line."""

import signal

import h5py
import numpy as np
import pytest

from endolift.cli import main
from teleop.errors import SessionError
from teleop.sessions.repair import lookup3, needs_repair, repair


def test_lookup3_matches_the_published_test_vectors():
    # Bob Jenkins' lookup3.c driver: hashlittle("", 0, 0) and "Four score and seven years ago"
    assert lookup3(b"") == 0xDEADBEEF
    assert lookup3(b"Four score and seven years ago") == 0x17770551
    assert lookup3(b"Four score and seven years ago", 1) == 0xCD628161


def test_a_killed_writers_file_opens_in_plain_h5py_after_repair(live_h5_writer, capsys):
    path, proc = live_h5_writer
    with pytest.raises(SessionError, match=r"is open in process \d+ \(a recording in progress\?\); not repaired$"):
        repair(path)                                   # still being written: left alone
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(path, "r")
    assert needs_repair(path)
    assert main(["repair", str(path)]) == 0
    assert capsys.readouterr().out.strip() == f"{path}: repaired (open-for-write flag cleared)"
    with h5py.File(path, "r") as f:                     # every flushed row, as the writer wrote it
        assert np.array_equal(f["x"][:], np.repeat(np.arange(50, dtype="f4")[:, None], 4, axis=1))
    assert main(["repair", str(path)]) == 0
    assert capsys.readouterr().out.strip() == f"{path}: closed cleanly, nothing to do"


def test_repair_refuses_what_is_not_an_hdf5_file(tmp_path, capsys):
    (tmp_path / "notes.h5").write_text("not hdf5")
    assert main(["repair", str(tmp_path / "notes.h5")]) == 2
    assert capsys.readouterr().err.strip() == f"error: {tmp_path / 'notes.h5'} is not an HDF5 file (no superblock signature)"
    assert main(["repair", str(tmp_path / "missing.h5")]) == 2
    assert capsys.readouterr().err.strip() == f"error: {tmp_path / 'missing.h5'}: no such file"
