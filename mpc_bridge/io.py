"""Atomic, resumable file output shared by every run of the toolkit, and files that load as data only.

Nothing is lost: every file is written to a temporary sibling and renamed into place, so a reader (or a
rerun after Ctrl-C) sees either the old or the new content, never a half-written file.

Nothing runs: a file the toolkit reads is data, never code. :func:`save_tree` / :func:`load_tree` store a tree of
dicts, lists, tuples, scalars and numpy arrays as an ``.npz`` (the structure as JSON, the arrays as ``.npy``
members) and read it back with ``allow_pickle=False``; :func:`file_sha256` and :func:`check_file` are the run
store's integrity checks (a checksum, and whether a CSV, JSON or zip file is whole).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import tempfile
import zipfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

__all__ = [
    "atomic_write",
    "atomic_write_text",
    "write_json",
    "read_json",
    "write_csv",
    "read_csv",
    "save_tree",
    "load_tree",
    "UnsafeFileError",
    "file_sha256",
    "check_file",
    "NUMERIC_COLUMNS",
]


def _file_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


_FILE_MODE = _file_mode()
"""Permissions of the files written here: what ``open(path, "w")`` would give under the process's umask."""


def atomic_write(path: str | os.PathLike, writer: Callable[[BinaryIO], None]) -> Path:
    """Write a file atomically.

    Parameters
    ----------
    path : str or path-like
        Destination. Its parent folder is created if missing.
    writer : callable
        Called with a binary file object open on a temporary file in the same folder; the temporary
        file is flushed, synced and renamed onto ``path`` only if ``writer`` returns without error.

    Returns
    -------
    pathlib.Path
        The destination path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, _FILE_MODE)  # mkstemp makes 0600; a result file gets the usual permissions
        with os.fdopen(fd, "wb") as fh:
            writer(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; see :func:`atomic_write`."""
    data = text.encode("utf-8")
    return atomic_write(path, lambda fh: fh.write(data))


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as indented, key-sorted JSON atomically (numpy values are converted)."""
    return atomic_write_text(path, json.dumps(_jsonable(obj), indent=2, sort_keys=True) + "\n")


def read_json(path: str | os.PathLike) -> Any:
    """Read a JSON file."""
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)


def _fmt(value: Any) -> Any:
    if isinstance(value, (float, np.floating)):
        return repr(float(value))  # shortest round-trip form: the same run gives the same bytes
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def write_csv(
    path: str | os.PathLike, rows: Iterable[Mapping[str, Any]], columns: Sequence[str] | None = None
) -> Path:
    """Write rows as a tidy CSV atomically.

    Parameters
    ----------
    path : str or path-like
        Destination file.
    rows : iterable of mapping
        One mapping per row. Missing keys are written empty.
    columns : sequence of str, optional
        Column order. Defaults to the keys of all rows in first-seen order.

    Returns
    -------
    pathlib.Path
        The destination path.
    """
    rows = list(rows)
    if columns is None:
        seen: dict[str, None] = {}
        for row in rows:
            for key in row:
                seen.setdefault(key, None)
        columns = list(seen)
    unknown = {k for row in rows for k in row} - set(columns)
    if unknown:
        raise ValueError(f"rows have keys not in columns: {sorted(unknown)}")
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _fmt(v) for k, v in row.items()})
    return atomic_write_text(path, buf.getvalue())


def read_csv(path: str | os.PathLike) -> list[dict[str, str]]:
    """Read a CSV written by :func:`write_csv` into a list of string-valued dicts."""
    with open(path, encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


# ------------------------------------------------------------------------------------ data-only tree files
class UnsafeFileError(ValueError):
    """A file was refused because reading it could run code (a pickle that names a global), or it is no file of
    ours; nothing it holds was run. The message is one line naming the file."""


_TREE_KEY = "__tree__"
_TREE_FORMAT = 1
_TAGS = ("__nd__", "__np__", "__tuple__", "__dict__", "__float__")


def _encode(obj: Any, arrays: list[np.ndarray]) -> Any:
    if isinstance(obj, np.generic):  # before int and float: numpy.float64 is a float, and reads back as itself
        if obj.dtype.hasobject:
            raise TypeError("a numpy object scalar cannot be stored as data")
        arrays.append(np.asarray(obj))
        return {"__np__": len(arrays) - 1}
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else {"__float__": repr(obj)}
    if isinstance(obj, np.ndarray):
        if obj.dtype.hasobject:
            raise TypeError(f"a numpy array of dtype {obj.dtype} cannot be stored as data (it holds objects)")
        arrays.append(obj)
        return {"__nd__": len(arrays) - 1}
    if isinstance(obj, tuple):
        return {"__tuple__": [_encode(v, arrays) for v in obj]}
    if isinstance(obj, list):
        return [_encode(v, arrays) for v in obj]
    if isinstance(obj, Mapping):
        if all(isinstance(k, str) and k not in _TAGS for k in obj):
            return {k: _encode(v, arrays) for k, v in obj.items()}
        return {"__dict__": [[_encode(k, arrays), _encode(v, arrays)] for k, v in obj.items()]}
    raise TypeError(f"{type(obj).__module__}.{type(obj).__name__} cannot be stored as data (dicts, lists, tuples, "
                    "str, int, float, bool, None and numpy arrays can)")


def _decode(obj: Any, arrays: Mapping[str, np.ndarray]) -> Any:
    if isinstance(obj, list):
        return [_decode(v, arrays) for v in obj]
    if not isinstance(obj, dict):
        return obj
    if len(obj) == 1:
        (tag, value), = obj.items()
        if tag == "__nd__":
            return arrays[f"a{int(value)}"]
        if tag == "__np__":
            return arrays[f"a{int(value)}"][()]
        if tag == "__tuple__":
            return tuple(_decode(v, arrays) for v in value)
        if tag == "__dict__":
            return {_hashable(_decode(k, arrays)): _decode(v, arrays) for k, v in value}
        if tag == "__float__":
            return float(value)
    return {k: _decode(v, arrays) for k, v in obj.items()}


def _hashable(key: Any) -> Any:
    return key.item() if isinstance(key, np.ndarray) and key.ndim == 0 else key


def save_tree(obj: Any, fh: BinaryIO) -> None:
    """Write a tree of plain data and numpy arrays to ``fh`` as an ``.npz`` that loads without pickle.

    Parameters
    ----------
    obj : object
        Dicts (any hashable plain keys), lists, tuples, ``str``, ``int`` (any size), ``float`` (NaN and inf too),
        ``bool``, ``None``, numpy arrays of a non-object dtype and numpy scalars, nested. Types are kept: a tuple
        reads back a tuple, a ``numpy.float64`` a ``numpy.float64``.
    fh : binary file object
        Where to write (e.g. the one :func:`atomic_write` gives).

    Raises
    ------
    TypeError
        Naming the first value of another type (an object that would need pickle).
    """
    arrays: list[np.ndarray] = []
    tree = json.dumps({"format": _TREE_FORMAT, "tree": _encode(obj, arrays)}, separators=(",", ":"))
    members = {f"a{i}": a for i, a in enumerate(arrays)}
    np.savez(fh, **{_TREE_KEY: np.frombuffer(tree.encode("utf-8"), dtype=np.uint8)}, **members)


def load_tree(fh: BinaryIO | str | os.PathLike, *, name: str | None = None) -> Any:
    """Read a tree written by :func:`save_tree` (``numpy.load(allow_pickle=False)``: nothing in it can run).

    Parameters
    ----------
    fh : binary file object or path
        The ``.npz``.
    name : str, optional
        The file's name for messages (default: ``fh``'s path or name).

    Returns
    -------
    object
        The tree, as it was saved.

    Raises
    ------
    UnsafeFileError
        If the file holds pickled objects or is no tree of ours (one line naming it).
    ValueError
        If it cannot be read (truncated, corrupt).
    """
    label = name or str(getattr(fh, "name", fh))
    try:
        with np.load(fh, allow_pickle=False) as npz:
            if _TREE_KEY not in npz.files:
                raise UnsafeFileError(f"{label} is no data file of mpc-bridge (no {_TREE_KEY} member); refused")
            arrays = {k: npz[k] for k in npz.files if k != _TREE_KEY}
            head = json.loads(bytes(npz[_TREE_KEY]).decode("utf-8"))
    except UnsafeFileError:
        raise
    except ValueError as exc:
        if "allow_pickle" in str(exc) or "pickle" in str(exc).lower():
            raise UnsafeFileError(f"{label} was refused: it holds pickled objects, which could run code when read; "
                                  "nothing in it was run") from exc
        raise ValueError(f"{label} cannot be read ({type(exc).__name__}: {' '.join(str(exc).split())[:100]}); it is "
                         "truncated or corrupt") from exc
    except (OSError, EOFError, zipfile.BadZipFile, KeyError, UnicodeDecodeError) as exc:
        raise ValueError(f"{label} cannot be read ({type(exc).__name__}: {' '.join(str(exc).split())[:100]}); it is "
                         "truncated or corrupt") from exc
    if not isinstance(head, dict) or head.get("format") != _TREE_FORMAT or "tree" not in head:
        raise ValueError(f"{label} has an unknown data format (this version reads format {_TREE_FORMAT})")
    return _decode(head["tree"], arrays)


# ------------------------------------------------------------------------------------------------- integrity
NUMERIC_COLUMNS = {"eval.csv": ("step", "episode", "eval_return_mean", "eval_return_std")}
"""Per file name, the columns every row must hold a number in (and the file at least one row)."""


def file_sha256(path: str | os.PathLike) -> str:
    """The sha256 (hex) of a file's bytes.

    Parameters
    ----------
    path : str or path-like
        The file.

    Returns
    -------
    str
        64 hex digits.
    """
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _check_csv(path: Path) -> str | None:
    with open(path, encoding="utf-8", newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if not header or not any(header):
            return "is empty (no header)"
        width = len(header)
        numeric = [(c, header.index(c)) for c in NUMERIC_COLUMNS.get(path.name, ()) if c in header]
        missing = [c for c in NUMERIC_COLUMNS.get(path.name, ()) if c not in header]
        if missing:
            return f"has no column {missing[0]!r}"
        rows = 0
        for line, row in enumerate(reader, start=2):
            if len(row) != width:
                return f"row {line} has {len(row)} fields, the header {width}"
            for column, i in numeric:
                try:
                    float(row[i])
                except ValueError:
                    return f"row {line} has {row[i]!r} in the numeric column {column!r}"
            rows += 1
        if numeric and rows == 0:
            return "has no rows"
    return None


def check_file(path: str | os.PathLike) -> str | None:
    """Whether a run's file is whole and well formed, by its kind: what is wrong with it, or ``None``.

    A CSV must have a header and every row as many fields (for the files of :data:`NUMERIC_COLUMNS`, numbers
    there and at least one row); a JSON file must parse; a ``.pt`` or ``.npz`` (zip archives) must pass the
    archive's CRC check. Other files are only required to exist.

    Parameters
    ----------
    path : str or path-like
        The file.

    Returns
    -------
    str or None
        A short reason (``"is missing"``, ``"row 7 has 2 fields, the header 4"``, ...), ``None`` if it is fine.
    """
    path = Path(path)
    if not path.is_file():
        return "is missing"
    try:
        if path.suffix == ".csv":
            return _check_csv(path)
        if path.suffix == ".json":
            read_json(path)
        elif path.suffix in (".pt", ".npz"):
            if path.stat().st_size == 0:
                return "is empty"
            with zipfile.ZipFile(path) as archive:
                bad = archive.testzip()
            if bad is not None:
                return f"fails its archive's CRC check at {bad}"
    except (OSError, ValueError, UnicodeDecodeError, zipfile.BadZipFile, EOFError) as exc:
        return f"cannot be read ({type(exc).__name__}: {' '.join(str(exc).split())[:80]})"
    return None
