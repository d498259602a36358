"""``python -m bridge ...`` = ``phalanx foxglove ...`` (:mod:`phalanx.shell.entry`)."""

from phalanx.shell.entry import main

main("foxglove")
