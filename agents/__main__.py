"""``python -m agents SCENARIO --id N ...`` = ``phalanx agent SCENARIO --id N ...`` (:mod:`phalanx.shell.entry`)."""

from phalanx.shell.entry import main

main("agent")
