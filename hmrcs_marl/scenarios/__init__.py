"""Scenarios: the shipped scenario files and the scene generator.

The ``.toml`` files here are package data, loaded by name with
:func:`hmrcs_marl.config.load_scenario` (``hmrcs scenarios`` lists them):

* ``paper_sim`` and ``paper_experiment`` — the paper's simulation (Table 1, sec 4) and its
  real-robot experiment (sec 5);
* ``fleet_100`` — 100 robots, 300 obstacles, 30 traps: a generated ``lanes`` scene whose
  header holds the command that regenerates it (``docs/fleet.md``).

Modules:

* :mod:`hmrcs_marl.scenarios.generate` — procedural scenes at any size:
  :func:`generate` (TOML text), :func:`generate_scenario` (the validated
  :class:`~hmrcs_marl.config.Scenario`), :func:`find_traps`;
* :mod:`hmrcs_marl.scenarios.figure` — a scene's map (``draw_scene``);
* :mod:`hmrcs_marl.cli.scenarios` — ``hmrcs scenarios [list | generate ... | draw ...]``.

``hmrcs_marl.scenarios.generate`` is the function; the module of the same name is imported
as ``from hmrcs_marl.scenarios.generate import KINDS, ...``.
"""

from hmrcs_marl.scenarios.generate import (
    KINDS,
    GeneratorError,
    find_traps,
    generate,
    generate_scenario,
)

__all__ = ["KINDS", "GeneratorError", "find_traps", "generate", "generate_scenario"]
