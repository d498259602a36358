"""``python -m leader SCENARIO --id K ...`` = ``phalanx leader SCENARIO --id K ...`` (:mod:`phalanx.shell.entry`)."""

from phalanx.shell.entry import main

main("leader")
