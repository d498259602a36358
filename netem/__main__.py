"""``python -m netem SCENARIO ...`` = ``phalanx netem SCENARIO ...`` (:mod:`phalanx.shell.entry`)."""

from phalanx.shell.entry import main

main("netem")
