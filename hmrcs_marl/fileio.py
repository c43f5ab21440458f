"""Output safety: check an output path before any work starts, then write it atomically.

Every file the package writes for a user (``hmrcs kb export``, ``--record-humans``) follows the
same rules, checked by :func:`check_output` before the first episode or query:

* a directory, or a path whose folder does not exist, is an error;
* the output is never one of the inputs (``protect``): the same file, by any path or link;
* an existing SQLite file (a knowledge base) is never replaced, whatever ``force`` says;
* any other existing file is replaced only with ``force`` (the CLI's ``--force``).

:func:`atomic_write` then writes the file in one step: a temp file in the same folder,
flushed and fsynced, renamed over the target. A reader sees the old file or the new one,
never half of one, and a crash leaves no temp file behind.

The stores and traces identify what they read by its first bytes: :data:`SQLITE_MAGIC` for
an SQLite file, :func:`read_npy_header` for a stored array (its shape and dtype, read and
bounded before any of its data).
"""

from __future__ import annotations

import io
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import BinaryIO, NamedTuple

import numpy as np

__all__ = ["OutputError", "check_output", "atomic_write", "is_sqlite_file", "SQLITE_MAGIC",
           "NpyHeader", "NpyHeaderTooLong", "read_npy_header"]

#: The first 16 bytes of every SQLite database file.
SQLITE_MAGIC = b"SQLite format 3\x00"
_SQLITE_MAGIC = SQLITE_MAGIC


class OutputError(ValueError):
    """An output path cannot or must not be written; the message names it and says why."""


def is_sqlite_file(path: str | Path) -> bool:
    """True when ``path`` is a readable file that starts with the SQLite header."""
    try:
        with open(path, "rb") as f:
            return f.read(len(_SQLITE_MAGIC)) == _SQLITE_MAGIC
    except OSError:
        return False


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist: compare where they would be
        return a.resolve() == b.resolve()


def check_output(path: str | Path, *, force: bool = False, protect: Iterable[str | Path] = (),
                 what: str = "output") -> Path:
    """Validate an output path before any work starts; returns it as a :class:`Path`.

    Args:
        path: the file to be written.
        force: replace an existing file (never a knowledge base, never an input).
        protect: the run's input files; the output must be none of them.
        what: what the file is, for the messages (``"export"``, ``"recording"``).

    Raises:
        OutputError: naming the path and the reason.
    """
    p = Path(path)
    if p.is_dir():
        raise OutputError(f"{p}: is a directory, expected a file for the {what}")
    parent = p.parent
    if not parent.is_dir():
        raise OutputError(f"{p}: no such folder {parent} for the {what}")
    if is_sqlite_file(p):
        raise OutputError(f"{p}: is an SQLite file (a knowledge base); never write onto an "
                          f"existing knowledge base: choose another file for the {what}")
    for q in protect:
        if _same_file(p, Path(q)):
            raise OutputError(f"{p}: is the input file {q}; the {what} must go to another "
                              "file")
    if not p.exists():
        return p
    if not force:
        raise OutputError(f"{p}: {what} file exists; pass --force to replace it")
    return p


def atomic_write(path: str | Path, data: str | bytes) -> None:
    """Write ``data`` (text is UTF-8) to ``path`` in one step: a temp file in the same folder
    (``mkstemp``), flushed and fsynced, given the usual mode (``0o666 & ~umask``), renamed
    over ``path``. On any failure the temp file is removed and ``path`` is untouched."""
    if isinstance(data, str):
        data = data.encode("utf-8")
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)  # anything but bytes fails here, and the temp file goes
            fh.flush()
            os.fsync(fh.fileno())
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # mkstemp makes 0600; give the usual mode
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class NpyHeader(NamedTuple):
    """A ``.npy`` array's header: what its data holds and where the data starts."""

    shape: tuple[int, ...]
    fortran_order: bool
    dtype: np.dtype
    data_offset: int  #: bytes from the start of the ``.npy`` bytes to the data


class NpyHeaderTooLong(ValueError):
    """A ``.npy`` header longer than the caller allows (numpy's own refusal advises an unsafe
    load, ``allow_pickle``, so it is never relayed)."""


def read_npy_header(f: BinaryIO, max_header: int) -> NpyHeader:
    """The header of the ``.npy`` bytes ``f`` reads from (format 1.0 or 2.0), read in one
    pass with its length checked against ``max_header`` before the header itself is read;
    ``f`` is left at the start of the data.

    Raises:
        NpyHeaderTooLong: the header is longer than ``max_header`` bytes.
        ValueError: not ``.npy`` bytes, another format version, a header that does not parse.
    """
    magic = f.read(8)
    if len(magic) < 8 or magic[:6] != b"\x93NUMPY":
        raise ValueError("no .npy magic (\\x93NUMPY) at the start")
    version = (magic[6], magic[7])
    if version not in ((1, 0), (2, 0)):
        raise ValueError(f".npy format version {version[0]}.{version[1]}, expected 1.0 or 2.0")
    size = 2 if version == (1, 0) else 4
    raw = f.read(size)
    length = int.from_bytes(raw, "little")
    if len(raw) < size:
        raise ValueError("the .npy header's length is cut short")
    if length > max_header:
        raise NpyHeaderTooLong(f"its .npy header is {length} bytes, more than the {max_header} "
                               "an array's shape and dtype take")
    text = f.read(length)
    if len(text) < length:
        raise ValueError("the .npy header is cut short")
    buf = io.BytesIO(magic + raw + text)
    np.lib.format.read_magic(buf)
    read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
            else np.lib.format.read_array_header_2_0)
    shape, fortran, dtype = read(buf, max_header_size=max(max_header, 1))
    return NpyHeader(tuple(shape), bool(fortran), dtype, 8 + size + length)
