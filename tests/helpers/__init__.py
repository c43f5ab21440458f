"""What the tests share, in one place (``tests/helpers/``; ``pythonpath = ["tests"]`` in
pyproject.toml makes it importable as ``helpers`` from every folder of ``tests/``).

- :mod:`helpers` (this module): :data:`ROOT` (the repository), :data:`DATA` (``tests/data/``,
  the scenes several tests read) and :func:`scene`.
- :mod:`helpers.scenes`: scenario files written for a test (:func:`~helpers.scenes.write_text`,
  :func:`~helpers.scenes.write_toml`, :func:`~helpers.scenes.short_scenario`) and the robot
  rows of a hand-made scene (:func:`~helpers.scenes.robot`).
- :mod:`helpers.cli`: ``run(*argv)``, the ``hmrcs`` command line in this process.
- :mod:`helpers.procs`: ``descendants(pid)`` and ``traced_peak()``.
- :mod:`helpers.digests`: the sha256 digests of env outputs (a copy of what
  ``tests/test_step_bit_for_bit.py`` uses, which stays as pinned).
- :mod:`helpers.operators`: the operator configurations every info-key test runs.
- :mod:`helpers.kb`: a synthetic knowledge-base memory (``memory(i)``).
- :mod:`helpers.operate`: the ``hmrcs operate`` session and WebSocket page of the console
  tests (needs aiohttp: import it after ``pytest.importorskip("aiohttp")``).

Fixtures several test files use are in ``tests/conftest.py``.
"""

from __future__ import annotations

from pathlib import Path

#: The repository's root folder.
ROOT = Path(__file__).resolve().parents[2]
#: ``tests/data/``: the scenes that several tests read.
DATA = ROOT / "tests" / "data"


def scene(name: str) -> str:
    """The text of ``tests/data/<name>.toml``."""
    return (DATA / f"{name}.toml").read_text(encoding="utf-8")
