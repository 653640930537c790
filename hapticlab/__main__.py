"""``python -m hapticlab``: the ``hapticlab`` command (:func:`hapticlab.cli.main`)."""

import sys

from hapticlab.cli import main

sys.exit(main())
