"""The bridge's front door: ``--host:--port`` for Foxglove clients, piped to the SDK's server.

No Zenoh here. The foxglove-sdk server listens on loopback; :class:`FrontDoor` accepts the
clients, rewrites the handshake of one that offers only the protocol's old name
(:func:`bridge.logic.rewrite_request`) and pipes the bytes both ways, untouched after the handshake.
"""

from __future__ import annotations

import asyncio
import threading

from bridge.logic import MAX_HEAD_BYTES, rewrite_request, rewrite_response


class FrontDoor:
    """``--host:--port`` for the clients: each connection is piped to the SDK's server on loopback,
    its handshake rewritten for a client that offers only ``foxglove.websocket.v1`` (see
    :func:`bridge.logic.rewrite_request`); nothing after the handshake is touched. Its own event
    loop on a daemon thread; a connection that fails closes alone."""

    def __init__(self, host: str, port: int, upstream_port: int):
        self.upstream_port = upstream_port
        self.loop = asyncio.new_event_loop()
        self.server = self.loop.run_until_complete(asyncio.start_server(self._client, host, port, limit=MAX_HEAD_BYTES))
        self.port = int(self.server.sockets[0].getsockname()[1])
        self.thread = threading.Thread(target=self.loop.run_forever, name="front-door", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def stop(self) -> None:
        self.loop.call_soon_threadsafe(self.server.close)
        self.loop.call_soon_threadsafe(self.loop.stop)

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        up_w: asyncio.StreamWriter | None = None
        try:
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), timeout=10.0)
            head, legacy = rewrite_request(head)
            up_r, up_w = await asyncio.open_connection("127.0.0.1", self.upstream_port, limit=MAX_HEAD_BYTES)
            up_w.write(head)
            await up_w.drain()
            if legacy:
                answer = await asyncio.wait_for(up_r.readuntil(b"\r\n\r\n"), timeout=10.0)
                writer.write(rewrite_response(answer))
                await writer.drain()
            pipes = [asyncio.ensure_future(_pipe(reader, up_w)), asyncio.ensure_future(_pipe(up_r, writer))]
            _done, pending = await asyncio.wait(pipes, return_when=asyncio.FIRST_COMPLETED)
            for task in pending:
                task.cancel()
        except (TimeoutError, asyncio.IncompleteReadError, asyncio.LimitOverrunError, OSError):
            pass  # not a WebSocket handshake, or gone: this connection only
        finally:
            for w in (writer, up_w):
                if w is not None:
                    w.close()


async def _pipe(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
    try:
        while data := await src.read(1 << 16):
            dst.write(data)
            await dst.drain()
    except (OSError, asyncio.IncompleteReadError):
        pass
