"""``python -m recorder OUT.mcap ...`` = ``phalanx record OUT.mcap ...`` (:mod:`phalanx.shell.entry`)."""

from phalanx.shell.entry import main

main("record")
