"""The ``hmrcs`` command: :func:`hmrcs_marl.cli.main.main` parses and dispatches; one module
per command family (``plot``, ``sweep``, ``scenarios``)."""
