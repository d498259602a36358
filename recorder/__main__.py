"""``python -m recorder OUT.mcap ...`` = ``phalanx record OUT.mcap ...``, ended with ``exit_now`` (no
seconds-long interpreter finalization once the file is finished: phalanx up's SIGTERM grace is 3 s)."""

import signal


def _early_stop(signum, frame):  # until the command installs its own handlers (slow imports)
    raise SystemExit(0)


signal.signal(signal.SIGTERM, _early_stop)
signal.signal(signal.SIGINT, _early_stop)

# the shell first: it sets one BLAS thread (and Zenoh's pool sizes) before numpy loads
from phalanx.shell.command import exit_now  # noqa: E402

# isort: split
from recorder import node  # noqa: E402

exit_now("record", node)
