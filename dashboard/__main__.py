"""``python -m dashboard SCENARIO ...`` = ``phalanx dashboard SCENARIO ...`` (:mod:`phalanx.shell.entry`)."""

from phalanx.shell.entry import main

main("dashboard")
