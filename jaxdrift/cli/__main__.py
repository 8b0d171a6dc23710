import sys

from jaxdrift.cli import main

sys.exit(main())
