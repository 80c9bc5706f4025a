"""``python -m server.cli ARGS``: the same as ``talus ARGS``."""

import sys

from server.cli.main import main

sys.exit(main())
