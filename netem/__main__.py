"""``python -m netem SCENARIO ...`` = ``phalanx netem SCENARIO ...``."""

import sys

from phalanx.cli import main

raise SystemExit(main(["netem", *sys.argv[1:]]))
