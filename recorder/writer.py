"""The recorder's writing side: received messages into one MCAP file, off the receive threads.

No Zenoh here (:mod:`recorder.node` feeds it). :class:`Recorder` is a queue and a writer thread
around a :class:`~phalanx.core.mcapio.RecordingWriter`: the Zenoh callbacks only enqueue
``(key, payload bytes, receive time)``; the writer thread writes, derives the Foxglove views
(:mod:`phalanx.core.foxglove`: each payload is parsed once, for its stamps and for the tap),
flushes every ``flush_s`` (≤ 1 s of data at risk on SIGKILL) and rewrites the heartbeat file
with the number of messages on disk after every flush. :meth:`Recorder.linger` keeps receiving
after a stop until nothing is in flight; :meth:`Recorder.stop` drains the queue and finishes the
file (summary, per-key counts, stats).
"""

from __future__ import annotations

import logging
import os
import queue
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import orjson

from phalanx import __version__
from phalanx.core import mcapio
from phalanx.core.errors import PhalanxError
from phalanx.core.foxglove import FoxgloveTap, Out, Shape

log = logging.getLogger("phalanx.recorder")

_STOP = object()


class RecorderError(PhalanxError):
    pass


def write_heartbeat(path: str | None, status: dict[str, Any]) -> None:
    if not path:
        return
    tmp = f"{path}.tmp"
    try:
        with open(tmp, "wb") as f:
            f.write(orjson.dumps(status) + b"\n")
        os.replace(tmp, path)
    except OSError as err:
        log.warning("heartbeat %s: %s", path, err)


# --------------------------------------------------------------------------------------------
# Scenario and design for the file's self-description


def scenario_and_shape(ref: str | None, *, dt: float | None, sample_s: float | None) -> tuple[Any, Shape]:
    """The scenario as written (it is attached so: the run's dt, duration and sample period, when
    ``phalanx up`` overrides them, go in the file's metadata, :func:`recording_meta`, where report
    and replay read them) and the swarm's shape on the run's grid (learned without a scenario)."""
    if not ref:
        return None, Shape(dt=dt, sample_s=sample_s or 0.01)
    from phalanx.core.scenario import load_scenario, sample_period

    sc = load_scenario(ref)
    step = dt or sc.timing.dt
    sample = sample_s if sample_s is not None else sample_period(sc.timing.sample_s, step)
    return sc, Shape.of(sc, dt=step, sample_s=sample)


def recording_meta(
    rec: Recorder, sc: Any, *, dt: float | None, duration_s: float | None, sample_s: float | None
) -> dict[str, str]:
    """The file's ``phalanx.recording`` metadata: what was recorded, by what, how."""
    return {
        "run": rec.run,
        "version": __version__,
        "recorder": mcapio.LIBRARY,
        "started_ns": str(rec.started_ns),
        "scenario": sc.name if sc is not None else "",
        "dt": "" if dt is None else repr(dt),
        "duration_s": "" if duration_s is None else repr(duration_s),
        "sample_s": "" if sample_s is None else repr(sample_s),
        "command": " ".join(sys.argv),
    }


# --------------------------------------------------------------------------------------------
# The recorder


class Recorder:
    """Queue + writer thread around a RecordingWriter; feed it with :meth:`on_sample`."""

    def __init__(
        self,
        out: str | Path,
        run: str,
        *,
        flush_s: float = 0.5,
        chunk_size: int = 1 << 20,
        heartbeat: str | None = None,
        tap: FoxgloveTap | None = None,
    ):
        self.out = Path(out)
        self.run = run
        self.flush_s = flush_s
        self.heartbeat = heartbeat
        self.q: queue.SimpleQueue = queue.SimpleQueue()
        self.writer = mcapio.RecordingWriter(self.out, chunk_size=chunk_size)
        self.skipped: Counter[str] = Counter()
        self.errors: list[str] = []
        self.max_queue = 0
        self.started_ns = time.time_ns()
        self._thread = threading.Thread(target=self._loop, name="mcap-writer", daemon=True)
        self._pending = 0
        self.received = 0
        self.attached: list[str] = []
        self.tap = tap
        if tap is not None:
            for spec in tap.channels():
                self.writer.declare(spec.topic, spec.schema_name, spec.schema)

    # ---- called from Zenoh callbacks: enqueue only ----
    def on_sample(self, sample) -> None:
        self.q.put((str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))
        self.received += 1  # one callback thread per subscriber: no lost updates

    def linger(self, quiet_s: float = 0.25, max_s: float = 1.0) -> None:
        """After a stop request, keep receiving until nothing arrived for quiet_s (messages
        still in flight when a run ends), at most max_s."""
        end = time.monotonic() + max_s
        last, last_change = self.received, time.monotonic()
        while time.monotonic() < end:
            time.sleep(0.05)
            if self.received != last:
                last, last_change = self.received, time.monotonic()
            elif time.monotonic() - last_change >= quiet_s:
                return

    def on_liveliness(self, token: str, alive: bool) -> None:
        self.q.put(("__alive__", (token, alive), time.time_ns()))

    def attach_later(self, name: str, data: bytes) -> None:
        self.q.put(("__attach__", (name, data), time.time_ns()))

    def attack_listing(self, data: dict[str, Any]) -> None:
        """The adversary's ``list`` reply (for the events log: parameters of attacks by command)."""
        self.q.put(("__listing__", data, time.time_ns()))

    # ---- lifecycle ----
    def start(self, meta: dict[str, Any]) -> None:
        self.writer.metadata(mcapio.META_RECORDING, meta)
        self.writer.flush()  # the header reaches the disk at once
        self._thread.start()

    def stop(self) -> None:
        if self._thread.ident is not None:  # started
            self.q.put(_STOP)
            self._thread.join()
        if self.tap is not None:
            self._derive(lambda tap: tap.finish(time.time_ns()))
        stats = {
            "queue_max": self.max_queue,
            "skipped": dict(self.skipped),
            "errors": self.errors[:20],
            "started_ns": self.started_ns,
            "finished_ns": time.time_ns(),
        }
        self.writer.finish(stats)
        self._beat(final=True)

    def _beat(self, final: bool = False) -> None:
        write_heartbeat(
            self.heartbeat,
            {
                "role": "recorder",
                "run": self.run,
                "t_ns": time.time_ns(),
                "messages": sum(self.writer.counts.values()),
                "keys": len(self.writer.counts),
                "queue": self.q.qsize(),
                "attachments": list(self.attached),
                "derived": sum(self.writer.derived.values()),
                "finished": final,
            },
        )

    def _handle(self, item) -> None:
        key, payload, t_ns = item
        tap = self.tap
        if key == "__alive__":
            token, alive = payload
            self.writer.write_liveliness(self.run, token, alive, t_ns)
            if tap is not None:
                self._derive(lambda tap: tap.liveliness(token, alive, t_ns))
        elif key == "__attach__":
            name, data = payload
            self.writer.attach(name, data, t_ns)
            self.attached.append(name)
        elif key == "__listing__":
            if tap is not None:
                self._derive(lambda tap: tap.attack_listing(payload, t_ns))
            return
        elif mcapio.is_recorded_key(key):
            if tap is None:
                self.writer.write(key, payload, t_ns)
            else:
                try:  # parsed once: the stamps and the tap
                    obj = orjson.loads(payload)
                except orjson.JSONDecodeError:
                    obj = None
                pub, seq = mcapio.stamps_of_obj(obj)
                self.writer.write(key, payload, t_ns, publish_time_ns=pub, sequence=seq)
                self._derive(lambda tap: tap.feed(key, payload, t_ns, obj))
        else:
            self.skipped[key] += 1
            return
        self._pending += 1

    def _derive(self, step: Any) -> None:
        """Write what the tap derives; a failure of the tap never costs a received message."""
        try:
            outs: list[Out] = step(self.tap)
        except Exception as err:  # noqa: BLE001 - the recording goes on without that view
            if len(self.errors) < 100:
                self.errors.append(f"foxglove: {err.__class__.__name__}: {err}")
            log.warning("foxglove view: %s", err)
            return
        for o in outs:
            self.writer.write_derived(o.topic, o.data, o.log_ns, o.publish_ns, o.sequence)
            self._pending += 1

    def _loop(self) -> None:
        q = self.q
        next_flush = time.monotonic() + self.flush_s
        while True:
            timeout = max(0.0, next_flush - time.monotonic())
            try:
                item = q.get(timeout=timeout)
            except queue.Empty:
                item = None
            stop = item is _STOP
            if item is not None and not stop:
                self.max_queue = max(self.max_queue, q.qsize() + 1)
                try:
                    self._handle(item)
                    # drain what is there without re-arming the timer each time
                    for _ in range(10000):
                        item = q.get_nowait()
                        if item is _STOP:
                            stop = True
                            break
                        self._handle(item)
                except queue.Empty:
                    pass
                except Exception as err:  # noqa: BLE001 - the writer never dies of one message
                    if len(self.errors) < 100:
                        self.errors.append(f"{err.__class__.__name__}: {err}")
                    log.warning("write failed: %s", err)
            if stop:
                return
            if time.monotonic() >= next_flush:
                if self._pending:
                    self.writer.flush()
                    self._pending = 0
                self._beat()
                next_flush = time.monotonic() + self.flush_s


def design_attachment(rec: Recorder, sc, dt: float | None = None) -> None:
    """Compute the design certificate (its sampled loop at the run's ``dt``) off the hot path and
    attach it when ready."""
    try:
        from phalanx.core.design import design

        cert = design(sc, dt=dt).to_json()
        rec.attach_later(mcapio.ATT_DESIGN, orjson.dumps(cert, option=orjson.OPT_SERIALIZE_NUMPY))
    except Exception as err:  # noqa: BLE001 - a design failure must not stop the recording
        rec.errors.append(f"design: {err}")
        log.warning("design certificate not attached: %s", err)


def warm_simulator() -> None:
    """Load the simulator's modules (the scene's metrics import them) off the writer thread."""
    import phalanx.core.simulate  # noqa: F401
