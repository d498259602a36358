"""The ``phalanx`` command line and ``phalanx up``: the top layer, over the process packages.

:mod:`phalanx.cli.main` is the command table, :mod:`phalanx.cli.commands` the commands that are
not a process of their own, :mod:`phalanx.cli.up` the supervisor of a whole swarm (with
:mod:`phalanx.cli.conductor`, the start of a realtime run, and :mod:`phalanx.cli.faults`).
Nothing below imports this package; ``lint-imports`` checks it.
"""

# the shell first: it sets one BLAS thread per process (and Zenoh's pool sizes) before numpy loads
import phalanx.shell  # noqa: F401
