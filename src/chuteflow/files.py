"""Files, written atomically (a reader sees the old content or the new, never a part), and the
tables (CSV) every output uses."""

from __future__ import annotations

import csv
import os
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: The process's umask, read once at import (reading it means setting it, which is not safe
#: while a Dask worker's threads write).
_UMASK = _read_umask()


def atomic_write(path: str | Path, write: Callable[[IO[Any]], None], binary: bool) -> None:
    """Call ``write(fh)`` on a temporary file beside ``path``, fsync it, then rename it. The
    file gets the mode a plain ``open`` would give (0666 less the umask), not mkstemp's 0600,
    so that others sharing a cluster's results can read them."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)
        with os.fdopen(fd, "wb" if binary else "w") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write(path, lambda fh: fh.write(text), binary=False)


def atomic_savez(path: str | Path, **arrays: Any) -> None:
    atomic_write(path, lambda fh: np.savez(fh, **arrays), binary=True)


def write_csv(path: str | Path, columns: Mapping[str, Sequence[Any]] | None = None,
                rows: Sequence[Mapping[str, Any]] | None = None,
                fmt: str | Mapping[str, str] = ".6g", comment: str | None = None,
                names: Sequence[str] | None = None) -> None:  # fmt: skip
    """A CSV file through the csv module, atomically: from ``columns`` (name -> values) or
    ``rows`` (dicts with the keys ``names``, by default every key of the rows in the order
    they first appear: a key some rows lack is an empty cell in theirs), a header line first
    (after ``# comment`` if given).
    Floats are written with ``fmt`` (one format, or one per column; others ``.6g``), None
    as an empty cell, anything else as ``str``."""
    if columns is not None:
        names = list(columns)
        rows = [dict(zip(names, r, strict=True)) for r in zip(*columns.values(), strict=True)]
    else:
        rows = list(rows or [])
        names = list(names if names is not None else dict.fromkeys(k for r in rows for k in r))

    def cell(name: str, v: Any) -> str:
        if v is None:
            return ""
        if isinstance(v, (float, np.floating)):
            f = fmt if isinstance(fmt, str) else fmt.get(name, ".6g")
            return format(float(v), f)
        return str(v)

    def write(fh: IO[Any]) -> None:
        if comment is not None:
            fh.write(f"# {comment}\n")
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(names)
        w.writerows([cell(n, r.get(n)) for n in names] for r in rows)

    atomic_write(path, write, binary=False)


def read_csv(path: str | Path) -> tuple[str, dict[str, np.ndarray]]:
    """A numeric CSV as :func:`write_csv` writes it: its comment ("" if none) and its columns
    as float arrays (empty cells NaN)."""
    with open(path, newline="") as fh:
        lines = fh.read().splitlines()
    commented = bool(lines) and lines[0].startswith("#")
    comment = lines[0][1:].strip() if commented else ""
    body = lines[1:] if commented else lines
    reader = csv.reader(body)
    names = next(reader, [])
    data = [[float(c) if c.strip() else np.nan for c in r] for r in reader if r]
    arr = np.array(data, dtype=float).reshape(len(data), len(names))
    return comment, {n: arr[:, k] for k, n in enumerate(names)}
