"""``python -m jaxdrift``: the same command line as ``jaxdrift``."""

import sys

from jaxdrift.cli import main

sys.exit(main())
