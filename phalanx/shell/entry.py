"""``python -m <process package>``: one entry for every role (``agents``, ``leader``, ``netem``,
``adversary``, ``recorder``, ``dashboard``, ``bridge``). Each ``__main__`` is three lines::

    from phalanx.shell import entry  # first: the shell sets one BLAS thread before numpy loads
    entry.early_stop()
    from agents import node
    entry.main("agent", node)

Importing this module is cheap (no numpy, no Zenoh). :func:`early_stop`: SIGTERM/SIGINT end the
process at once while the role's module loads (imports take seconds on a loaded machine), until
the command installs its own handlers; :func:`main` runs the command and leaves with
:func:`phalanx.shell.command.exit_now` (no seconds-long interpreter finalization once the session
is closed: `phalanx up`'s SIGTERM grace is 3 s).
"""

from __future__ import annotations

import signal
from typing import Any

from phalanx.shell.command import CommandModule, exit_now


def _early_stop(signum: int, frame: Any) -> None:  # noqa: ARG001
    raise SystemExit(0)


def early_stop() -> None:
    """Until the command has loaded: a stop signal ends the process at once."""
    signal.signal(signal.SIGTERM, _early_stop)
    signal.signal(signal.SIGINT, _early_stop)


def main(command: str, module: CommandModule) -> None:
    """Run ``phalanx <command> argv...`` as this process, with ``module``'s configure/run, and leave."""
    exit_now(command, module)
