"""``python -m agents SCENARIO --id N ...`` = ``phalanx agent SCENARIO --id N ...``."""

import sys

from phalanx.cli import main

raise SystemExit(main(["agent", *sys.argv[1:]]))
