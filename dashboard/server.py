"""The dashboard's HTTP server as a role of the shell's service loop (no Zenoh here).

:class:`WebServer` runs uvicorn in a thread of its own, so uvicorn installs no signal handler: the
process's one stop event (:class:`phalanx.shell.node.Node`'s) ends it, through
:func:`phalanx.shell.runtime.run_service`, which then calls :meth:`WebServer.finish`.
"""

from __future__ import annotations

import socket
import threading
from typing import Any

from phalanx.shell.runtime import ServiceRole

GRACE_S = 1  # open requests (an SSE stream) get this long at shutdown, then are cancelled


class WebServer(ServiceRole):
    """``app`` served on ``sock`` (HTTPS with ``tls`` = (certificate, key)), watched until it ends
    or the node stops; :meth:`finish` shuts it down and re-raises what ended it (a failed startup
    is uvicorn's ``SystemExit(3)``)."""

    every_s = 0.2

    def __init__(self, app: Any, sock: socket.socket, *, tls: tuple[Any, Any] | None = None):
        import uvicorn

        config = uvicorn.Config(
            app,
            log_level="warning",
            timeout_graceful_shutdown=GRACE_S,
            lifespan="on",
            access_log=False,
            ssl_certfile=str(tls[0]) if tls else None,
            ssl_keyfile=str(tls[1]) if tls else None,
        )
        self.server = uvicorn.Server(config)
        self.sock = sock
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._serve, name="uvicorn", daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        try:
            self.server.run(sockets=[self.sock])
        except BaseException as err:  # noqa: BLE001 - for the main thread (SystemExit included)
            self.error = err

    def poll(self) -> bool:
        return self.thread.is_alive()

    def finish(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=5 * GRACE_S + 2)
        self.sock.close()
        if self.error is not None:
            raise self.error
