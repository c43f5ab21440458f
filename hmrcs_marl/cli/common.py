"""What every ``hmrcs`` command shares (torch-free: importing it imports no optional extra).

* :func:`strict_json` — a result as strict JSON (a value that is not a finite number is
  ``null``), what ``--json`` prints;
* :func:`metric_table` — an evaluation result as text, one column per Table 2 metric;
* the flags several commands take, written once: :func:`add_steps` (``--steps N``, a positive
  number), :func:`add_quick`, :func:`add_force`, :func:`add_seeds`, :func:`add_json`;
* :func:`add_dataclass_flags` — one flag per field of a config dataclass, with the field's
  documentation (:func:`hmrcs_marl.validation.field_doc`) and default in ``--help``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import types
import typing
from collections.abc import Iterable
from typing import Any

from hmrcs_marl.eval.metrics import format_value
from hmrcs_marl.eval.runner import strict_json_data
from hmrcs_marl.metrics import METRIC_KEYS
from hmrcs_marl.validation import field_doc

__all__ = ["strict_json", "metric_table", "format_metric", "positive_steps", "add_steps",
           "add_quick", "add_force", "add_seeds", "add_json", "field_default", "parse_ints",
           "add_dataclass_flags", "dataclass_values"]


def metric_table(result: dict) -> str:
    """The eval result as text: one column per metric (``METRIC_KEYS``), full names."""
    widths = [max(len(k), 7) for k in METRIC_KEYS]

    def line(seed, robot, row) -> str:
        return f"{seed:>4} {robot:<8} " + " ".join(
            f"{format_metric(row[k]):>{w}}" for k, w in zip(METRIC_KEYS, widths))

    lines = [f"scenario={result['scenario']} supervisor={result['supervisor']} "
             f"human={result['human']}", line("seed", "robot", {k: k for k in METRIC_KEYS})]
    for ep in result["episodes"]:
        for name, row in [*ep["robots"].items(), ("total", ep["total"])]:
            lines.append(line(ep["seed"], name, row))
    lines.append(line("mean", "total", result["summary"]))
    return "\n".join(lines)


def format_metric(v) -> str:
    return format_value(v)


def strict_json(data) -> str:
    """Strict JSON: a number that is not finite (a missing distance) is ``null``."""
    return json.dumps(strict_json_data(data), indent=2, allow_nan=False)


# ------------------------------------------------------------------------ shared flags
def positive_steps(text: str) -> int:
    """``--steps N``'s type: a positive whole number of steps."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive number of steps, got {text!r}")
    return value


def add_steps(p: argparse.ArgumentParser | argparse._ArgumentGroup, help: str) -> None:
    """``--steps N`` (default: None, the command's own)."""
    p.add_argument("--steps", type=positive_steps, default=None, metavar="N", help=help)


def add_quick(p: argparse.ArgumentParser | argparse._ArgumentGroup, help: str | None = None
              ) -> None:
    """``--quick``: a smoke run."""
    p.add_argument("--quick", action="store_true",
                   help=help or "a smoke run of a few seconds: checks the command runs, its "
                                "numbers mean little")


def add_force(p: argparse.ArgumentParser | argparse._ArgumentGroup, what: str) -> None:
    """``--force``: replace ``what`` when it exists (never an input or a knowledge base)."""
    p.add_argument("--force", action="store_true", help=f"replace {what}")


def add_seeds(p: argparse.ArgumentParser | argparse._ArgumentGroup, default: str = "0-9"
              ) -> None:
    """``--seeds``: e.g. ``0-9`` or ``1,3,5`` (:func:`hmrcs_marl.eval.runner.parse_seeds`)."""
    p.add_argument("--seeds", default=default,
                   help="the episodes' seeds, e.g. 0-9 or 1,3,5 (default: %(default)s)")


def add_json(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--json``: print one strict JSON object (:func:`strict_json`)."""
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (strict: a missing number is null)")


# --------------------------------------------------------------- dataclass → flags
def field_default(f: dataclasses.Field) -> Any:
    """A dataclass field's default value (its default, or what its factory makes)."""
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def parse_ints(text: str) -> tuple[int, ...]:
    """``128,128`` → ``(128, 128)`` (a tuple-of-int flag's type)."""
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers like 128,128, got {text!r}"
                                         ) from None


def add_dataclass_flags(p: argparse.ArgumentParser | argparse._ArgumentGroup, cls: type, *,
                        skip: Iterable[str] = (), unset: bool = False,
                        metavars: dict[str, str] | None = None, switches: bool = False) -> None:
    """One flag per field of dataclass ``cls``: ``--field-name`` (plus the field's
    ``metadata["aliases"]``), of the field's type, with its documentation
    (:func:`hmrcs_marl.validation.field_doc`) and its default in the help.

    A bool is ``--name`` / ``--no-name``; a tuple of ints is ``--name N,N``; ``X | None`` is
    an ``X``. ``unset``: every flag defaults to None (the caller keeps only what was given,
    e.g. options of several kinds); ``metavars``: a field's placeholder in ``--help``;
    ``switches``: a bool is a switch ``--name`` that is off unless given (no ``--no-name``).
    """
    hints = typing.get_type_hints(cls)
    skip = set(skip)
    for f in dataclasses.fields(cls):
        if f.name in skip or not f.init:
            continue
        flags = ["--" + f.name.replace("_", "-"), *f.metadata.get("aliases", ())]
        default = field_default(f)
        kind = hints[f.name]
        if typing.get_origin(kind) in (typing.Union, types.UnionType):  # X | None: X
            kind = next(a for a in typing.get_args(kind) if a is not type(None))
        doc = field_doc(f).replace("%", "%%")
        shown = ",".join(map(str, default)) if isinstance(default, tuple) else str(default)
        text = f"{doc} (default: {shown})"
        value = None if unset else default
        if kind is bool and switches:
            p.add_argument(*flags, dest=f.name, action="store_true", help=doc)
        elif kind is bool:
            p.add_argument(*flags, dest=f.name, action=argparse.BooleanOptionalAction,
                           default=value, help=text)
        elif typing.get_origin(kind) is tuple:
            p.add_argument(*flags, dest=f.name, type=parse_ints, default=value,
                           metavar="N,N", help=text)
        else:
            p.add_argument(*flags, dest=f.name, type=kind, default=value, help=text,
                           metavar=(metavars or {}).get(f.name, f.name.upper()))


def dataclass_values(args: argparse.Namespace, cls: type, skip: Iterable[str] = ()
                     ) -> dict[str, Any]:
    """The values of :func:`add_dataclass_flags`' flags in ``args``, by field name."""
    skip = set(skip)
    return {f.name: getattr(args, f.name) for f in dataclasses.fields(cls)
            if f.init and f.name not in skip and hasattr(args, f.name)}
