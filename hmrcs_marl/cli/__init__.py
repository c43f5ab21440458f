"""The ``hmrcs`` command line: :func:`hmrcs_marl.cli.main.main` builds the parser from
:data:`~hmrcs_marl.cli.main.COMMANDS` and runs the command with one error handler.

One module per command — ``eval``, ``render``, ``reproduce``, ``kb``, ``bench``, ``train``,
``sweep``, ``plot``, ``scenarios``, ``operate`` — each with ``add_parser(sub)``; what they share
(strict JSON, the metric table, ``--steps``/``--quick``/``--force``/``--seeds``/``--json``, a
config dataclass's fields as flags) is :mod:`hmrcs_marl.cli.common`, which imports no optional
extra.
"""
