"""``run(*argv)``: the ``hmrcs`` command line in this process, for the tests of its commands."""

from __future__ import annotations

import contextlib
import io

from hmrcs_marl.cli.main import main


def run(*argv) -> tuple[int, str, str]:
    """``hmrcs ARGV`` in this process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as stop:  # argparse's own usage errors
            code = stop.code
    return code, out.getvalue(), err.getvalue()
