"""``python -m adversary SCENARIO ...`` = ``phalanx adversary SCENARIO ...`` (:mod:`phalanx.shell.entry`)."""

from phalanx.shell import entry  # first: the shell sets one BLAS thread before numpy loads

entry.early_stop()  # the role's imports take seconds on a loaded machine: a stop ends them at once
# isort: split
from adversary import node  # noqa: E402

entry.main("adversary", node)
