"""The checks every config and file reader shares, written once.

* :func:`is_int` / :func:`check_int` — an integer (Python or NumPy) that is not a bool;
  :func:`is_number` — a real number (int or float, Python or NumPy) that is not a bool;
* :func:`check_keys` / :func:`from_mapping` — build a frozen config dataclass from a mapping
  (a TOML table, a JSON object, a trainer's dict), refusing unknown keys with the valid names;
* :func:`doc` / :func:`documented` / :func:`field_doc` — the one convention for a field's
  documentation: the text in its ``metadata["doc"]``, which the command-line flags (``--help``)
  and the docs read back.

Every error names where the value came from (``where``: a file, a table, a flag), so the
message says what to fix; ``error`` picks the reader's own ``ValueError`` subclass (a
``ScenarioError``, a ``RecordingError``, ...)::

    >>> from hmrcs_marl.validation import check_int
    >>> check_int(3, "seed", minimum=0)
    3
    >>> check_int(True, "seed")
    Traceback (most recent call last):
    ...
    ValueError: seed: expected an integer, got True
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")


def is_int(value: Any) -> bool:
    """True for a Python or NumPy integer; False for a bool (``True`` is not the number 1 here)."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def is_number(value: Any) -> bool:
    """True for a Python or NumPy int or float (finite or not); False for a bool."""
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, (bool, np.bool_)))


def check_int(value: Any, where: str, *, minimum: int | None = None,
              maximum: int | None = None, error: type[ValueError] = ValueError) -> int:
    """``value`` as a Python int, or an ``error`` naming ``where`` and the range it missed."""
    if not is_int(value):
        raise error(f"{where}: expected an integer, got {value!r}")
    if minimum is not None and value < minimum or maximum is not None and value > maximum:
        lo = "" if minimum is None else f"≥ {minimum}"
        hi = "" if maximum is None else f"≤ {maximum}"
        raise error(f"{where}: expected an integer {' and '.join(filter(None, (lo, hi)))}, "
                    f"got {value!r}")
    return int(value)


def check_keys(raw: Mapping[str, Any], valid: Iterable[str], where: str, *,
               error: type[ValueError] = ValueError, noun: str = "key",
               tail: str | None = None) -> None:
    """Refuse a mapping that is not one, or that holds a key outside ``valid``.

    The message is ``{where}: unknown {noun}(s) a, b {tail}``, the unknown keys sorted;
    ``tail`` is ``(expected: <the valid names, in their order>)`` unless given ("" for none).
    """
    if not isinstance(raw, Mapping):
        raise error(f"{where}: expected a table of keys, got {type(raw).__name__}")
    valid = tuple(valid)
    unknown = sorted(str(k) for k in raw if k not in valid)
    if unknown:
        tail = f"(expected: {', '.join(valid)})" if tail is None else tail
        raise error(f"{where}: unknown {noun}(s) {', '.join(unknown)}"
                    + (f" {tail}" if tail else ""))


def from_mapping(cls: type[T], raw: Mapping[str, Any], where: str | None = None,
                 exclude: Iterable[str] = ()) -> T:
    """``cls(**raw)`` for a dataclass ``cls``, after :func:`check_keys` against its init fields
    (less ``exclude``); the dataclass's own ``__post_init__`` checks the values."""
    where = cls.__name__ if where is None else where
    skip = set(exclude)
    names = [f.name for f in dataclasses.fields(cls) if f.init and f.name not in skip]
    check_keys(raw, names, where)
    return cls(**raw)


def doc(text: str, **metadata: Any) -> dict[str, Any]:
    """A field's metadata with its documentation: ``field(default=1, metadata=doc("…"))``."""
    return {"doc": text, **metadata}


def documented(default: Any, text: str, **metadata: Any) -> Any:
    """A dataclass field with a default and its documentation, in one line:
    ``window: int = documented(6, "Table 1: l_s = 6 samples.")`` is
    ``field(default=6, metadata=doc("Table 1: l_s = 6 samples."))``."""
    return dataclasses.field(default=default, metadata=doc(text, **metadata))


def field_doc(f: dataclasses.Field) -> str:
    """The documentation :func:`doc` gave field ``f`` ("" if none)."""
    return str(f.metadata.get("doc", ""))
