"""``hmrcs scenarios``: list the shipped scenarios, generate a new one, or draw one.

::

    hmrcs scenarios                  # the shipped scenarios, one name a line
    hmrcs scenarios list             # the same
    hmrcs scenarios generate --kind lanes --robots 100 --obstacles 300 --seed 0 \\
        --trap-rate 0.3 --out fleet.toml [--force]
    hmrcs scenarios draw fleet.toml --out fleet.png [--force]   # its map: paths, traps

``generate``'s kind options are flags derived from the fields of the kinds' option
dataclasses (:data:`hmrcs_marl.scenarios.generate.KINDS`): ``trap_rate`` is ``--trap-rate``,
a bool such as ``crossing`` is ``--crossing`` / ``--no-crossing``. A flag of another kind is
refused by name. ``--robots`` and ``--obstacles`` are capped at the generator's limits
(:data:`~hmrcs_marl.scenarios.generate.MAX_ROBOTS`, :data:`~hmrcs_marl.scenarios.generate
.MAX_OBSTACLES`), refused at once by flag. The scenario's name defaults to the ``--out``
file's name. The file is written atomically, never over an existing file without ``--force``.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import get_type_hints

from hmrcs_marl.cli.common import add_force
from hmrcs_marl.config import available_scenarios, load_scenario, scenario_from_dict, tomllib
from hmrcs_marl.fileio import atomic_write, check_output
from hmrcs_marl.scenarios.figure import draw_scene
from hmrcs_marl.scenarios.generate import (
    KINDS,
    MAX_OBSTACLES,
    MAX_ROBOTS,
    check_counts,
    find_traps,
    generate,
)
from hmrcs_marl.validation import field_doc

__all__ = ["add_parser"]


def _cmd_list(args: argparse.Namespace) -> int:
    print("\n".join(available_scenarios()))
    return 0


def _kind_fields() -> dict[str, tuple[dataclasses.Field, type, list[str]]]:
    """Each option field once: ``name → (field, type, the kinds that take it)``."""
    out: dict[str, tuple[dataclasses.Field, type, list[str]]] = {}
    for kind, cls in KINDS.items():
        hints = get_type_hints(cls)
        for f in dataclasses.fields(cls):
            out.setdefault(f.name, (f, hints[f.name], []))[2].append(kind)
    return out


def _cmd_generate(args: argparse.Namespace) -> int:
    check_counts(args.robots, args.obstacles, args.seed, prefix="--")  # the limits, at once
    out = Path(args.out)
    if out.suffix != ".toml":
        raise ValueError(f"--out: expected a .toml file, got {args.out}")
    check_output(out, force=args.force, what="scenario")
    options = {}
    for name, (_, _, kinds) in _kind_fields().items():
        value = getattr(args, name)
        if value is None:
            continue
        if args.kind not in kinds:
            flag = "--" + name.replace("_", "-")
            raise ValueError(f"{flag}: an option of kind {', '.join(kinds)}, not of "
                             f"{args.kind} (its options: "
                             f"{', '.join(f.name for f in dataclasses.fields(KINDS[args.kind]))})")
        options[name] = value
    if "name" not in options:
        options["name"] = out.stem
    text = generate(args.kind, args.robots, args.obstacles, args.seed, **options)
    atomic_write(out, text)
    sc = scenario_from_dict(tomllib.loads(text), source=str(out))
    print(f"{out}: {sc.name}, {args.kind}: {len(sc.robots)} robots, {len(sc.obstacles)} "
          f"obstacles, {len(find_traps(sc))} traps")
    return 0


def _cmd_draw(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix != ".png":
        raise ValueError(f"--out: expected a .png file, got {args.out}")
    inputs = [args.scenario] if Path(args.scenario).is_file() else []
    check_output(out, force=args.force, protect=inputs, what="figure")
    draw_scene(load_scenario(args.scenario), out)
    print(f"{out}: the map of {args.scenario}")
    return 0


def _add_generate_parser(actions: argparse._SubParsersAction) -> None:
    p = actions.add_parser(
        "generate", help="write a generated scene (lanes, warehouse, clutter) as a scenario "
                         "file")
    p.add_argument("--kind", required=True, choices=list(KINDS), help="the kind of scene")
    p.add_argument("--robots", type=int, required=True,
                   help=f"number of robots (1 to {MAX_ROBOTS})")
    p.add_argument("--obstacles", type=int, required=True,
                   help=f"number of obstacles, a trap's two included (0 to {MAX_OBSTACLES})")
    p.add_argument("--seed", type=int, required=True, help="the generator's root seed")
    p.add_argument("--out", required=True, metavar="FILE.toml", help="the scenario file")
    add_force(p, "an existing FILE")
    groups: dict[str, argparse._ArgumentGroup] = {}
    for name, (f, ftype, kinds) in _kind_fields().items():
        label = ("options of every kind" if len(kinds) == len(KINDS)
                 else f"{', '.join(kinds)} options")
        group = groups.setdefault(label, p.add_argument_group(label))
        flag = "--" + name.replace("_", "-")
        text = f"{field_doc(f)} (default: {f.default!r})".replace("%", "%%")
        if ftype is bool:
            group.add_argument(flag, dest=name, action=argparse.BooleanOptionalAction,
                               default=None, help=text)
        else:
            group.add_argument(flag, dest=name, type=ftype, default=None, help=text)
    p.set_defaults(func=_cmd_generate)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``hmrcs scenarios [list | generate ... | draw ...]`` on the ``hmrcs``
    subparsers."""
    p = sub.add_parser("scenarios", help="list the shipped scenarios, generate or draw one")
    p.set_defaults(func=_cmd_list)  # the bare form lists
    actions = p.add_subparsers(dest="action")
    actions.add_parser("list", help="list the shipped scenarios").set_defaults(func=_cmd_list)
    _add_generate_parser(actions)
    p = actions.add_parser("draw", help="draw a scenario's map (paths, obstacles, traps) to a "
                                        "PNG")
    p.add_argument("scenario", help="a shipped scenario's name or a .toml file")
    p.add_argument("--out", required=True, metavar="FILE.png", help="the figure")
    add_force(p, "an existing FILE")
    p.set_defaults(func=_cmd_draw)
