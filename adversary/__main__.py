"""``python -m adversary SCENARIO ...`` = ``phalanx adversary SCENARIO ...`` (:mod:`phalanx.shell.entry`)."""

from phalanx.shell.entry import main

main("adversary")
