"""``python -m netem SCENARIO ...`` = ``phalanx netem SCENARIO ...``."""

import signal


def _early_stop(signum, frame):  # until the runtime installs its own handlers (slow imports)
    raise SystemExit(0)


signal.signal(signal.SIGTERM, _early_stop)
signal.signal(signal.SIGINT, _early_stop)

from netem import node  # noqa: E402
from phalanx.shell.command import exit_now  # noqa: E402

exit_now("netem", node)
