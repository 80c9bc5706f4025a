"""The ``talus`` command line: :mod:`server.cli.main` (the entry point and its parser),
:mod:`server.cli.commands` (one module per subcommand), :mod:`server.cli.stack` (the
one-command stack behind ``talus serve --simulate``) and
:mod:`server.cli.identify_plots` (the figures ``talus identify --plot`` writes).

``python -m server.cli ARGS`` is ``talus ARGS``.
"""
