"""``python -m hmrcs_marl.cli``: the same as the ``hmrcs`` command."""

import sys

from hmrcs_marl.cli.main import main

sys.exit(main())
