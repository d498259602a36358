"""``python -m adversary SCENARIO ...`` = ``phalanx adversary SCENARIO ...``."""

import sys

from phalanx.cli import main

raise SystemExit(main(["adversary", *sys.argv[1:]]))
