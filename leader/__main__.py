"""``python -m leader SCENARIO --id K ...`` = ``phalanx leader SCENARIO --id K ...``."""

import sys

from phalanx.cli import main

raise SystemExit(main(["leader", *sys.argv[1:]]))
