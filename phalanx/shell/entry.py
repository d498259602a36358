"""``python -m <process package>``: one entry for every role (``agents``, ``leader``, ``netem``,
``adversary``, ``recorder``, ``dashboard``, ``bridge``).

Importing this module is cheap (no numpy, no Zenoh): SIGTERM/SIGINT end the process at once until
the command has loaded (imports take seconds on a loaded machine) and installed its own handlers;
then the command runs and the process leaves with ``exit_now`` (no seconds-long interpreter
finalization once the session is closed: `phalanx up`'s SIGTERM grace is 3 s).
"""

from __future__ import annotations

import signal
from typing import Any


def _early_stop(signum: int, frame: Any) -> None:  # noqa: ARG001
    raise SystemExit(0)


def main(command: str) -> None:
    """Run ``phalanx <command> argv...`` as this process and leave."""
    signal.signal(signal.SIGTERM, _early_stop)
    signal.signal(signal.SIGINT, _early_stop)
    from phalanx.shell.node import exit_now

    exit_now(command)
