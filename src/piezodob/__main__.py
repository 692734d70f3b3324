"""``python -m piezodob``: the command line (:func:`piezodob.cli.main`)."""

import sys

from piezodob.cli import main

sys.exit(main())
