"""Atomic writes: all or nothing, and files with the usual permissions."""

import os
import stat

import pytest

from mpc_bridge.io import atomic_write, read_csv, read_json, write_csv, write_json


def _mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def test_written_files_get_the_permissions_open_would_give(tmp_path):
    plain = tmp_path / "plain.txt"
    plain.write_text("x")  # what a user expects: 0666 under the umask, not mkstemp's 0600
    write_json(tmp_path / "a.json", {"x": 1})
    write_csv(tmp_path / "a.csv", [{"x": 1}])
    assert _mode(tmp_path / "a.json") == _mode(plain)
    assert _mode(tmp_path / "a.csv") == _mode(plain)
    mask = os.umask(0)
    os.umask(mask)
    assert _mode(tmp_path / "a.json") == 0o666 & ~mask != 0o600 or mask == 0o066


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "r.json"
    write_json(path, {"v": 1})

    def broken(fh):
        fh.write(b"{half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(path, broken)
    assert read_json(path) == {"v": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]


def test_csv_round_trip_keeps_floats_exact(tmp_path):
    write_csv(tmp_path / "f.csv", [{"a": 0.1 + 0.2, "b": 3}], ["a", "b"])
    row, = read_csv(tmp_path / "f.csv")
    assert float(row["a"]) == 0.1 + 0.2 and row["b"] == "3"
