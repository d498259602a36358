"""A free TCP port on loopback, for a Zenoh seed endpoint or a server (``phalanx up``, the tests,
the benchmarks): the one place that asks the kernel for one."""

from __future__ import annotations

import socket


def free_port(host: str = "127.0.0.1") -> int:
    """A port nothing listens on now (the kernel's pick; whoever binds it next gets it)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
