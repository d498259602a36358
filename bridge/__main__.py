"""``python -m bridge [--run ID] [--port 8765] [--host 127.0.0.1] [--scenario S]`` = ``phalanx foxglove ...``."""

import signal


def _early_stop(signum, frame):  # until the node installs its own handlers (slow imports)
    raise SystemExit(0)


signal.signal(signal.SIGTERM, _early_stop)
signal.signal(signal.SIGINT, _early_stop)

# the shell first: it sets one BLAS thread (and Zenoh's pool sizes) before numpy loads
from phalanx.shell.command import exit_now  # noqa: E402

# isort: split
from bridge import node  # noqa: E402

exit_now("foxglove", node)
