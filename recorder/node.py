"""The recorder process: every message of a run into one MCAP file (``phalanx record``).

Subscribes to ``phalanx/<run>/**`` (every data key; ``ctl/`` and ``alive/`` are skipped) and to
the liveliness tokens ``phalanx/<run>/alive/**`` (recorded on the ``phalanx/<run>/alive``
channel). Publishes nothing; declares the liveliness token ``phalanx/<run>/alive/recorder/0``
once it is subscribed, so ``phalanx up --record`` can wait for it before starting the run.

The Zenoh callbacks only enqueue ``(key, payload bytes, receive time)``; a writer thread owns the
:class:`~phalanx.core.mcapio.RecordingWriter`, flushes it every ``--flush-s`` (≤ 1 s of data at
risk on SIGKILL) and, on SIGTERM/SIGINT, keeps receiving until nothing is in flight (≤ 1 s),
drains the queue and finishes the file (summary, per-key counts, stats). With ``--scenario`` the
(effective: ``--dt``/``--duration``/``--sample`` applied) scenario is attached at start and the
design certificate as soon as it is computed (off the hot path; waited for ≤ 1 s at stop). The
``--heartbeat`` file is rewritten after every flush with the number of messages on disk.
This is the only file of the recorder that touches Zenoh for recording; :mod:`recorder.replay`
shares its session helpers.

Every recording also carries the Foxglove views of the run (:mod:`phalanx.core.foxglove`):
``/phalanx/<run>/scene`` (``foxglove.SceneUpdate``), ``/events`` (``foxglove.Log``) and
``/metrics``, derived on the writer thread from the same messages (each payload is parsed once,
for its stamps and for the tap; the tap decodes only sample-grid and changed messages). With
``--scenario`` the scene knows the swarm (γ, graphs, scenario attacks); without, it learns it
from the messages. Attacks started by command are looked up with a ``list`` query on
``ctl/adversary`` (from a thread of their own, at most every 0.5 s while one is unknown).
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import signal
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import orjson

from phalanx import __version__
from phalanx.core import mcapio, wire
from phalanx.core.errors import PhalanxError
from phalanx.core.foxglove import FoxgloveTap, Out, Shape
from phalanx.shell.node import attack_listing, drain_thread, zenoh_config
from phalanx.shell.settings import RecorderSettings, ZenohSettings, add_arguments

log = logging.getLogger("phalanx.recorder")

_STOP = object()


class RecorderError(PhalanxError):
    pass


# --------------------------------------------------------------------------------------------
# Zenoh session helpers (the config is phalanx.shell.node's)


def open_session(settings: ZenohSettings) -> Any:
    """A session with the processes' Zenoh config (:func:`phalanx.shell.node.zenoh_config`)."""
    import zenoh

    cfg = zenoh_config(settings)  # first: with --secure it sets Zenoh's log filter (denials)
    zenoh.init_log_from_env_or("error")
    try:
        return zenoh.open(cfg)
    except Exception as err:  # zenoh raises ZError for bad endpoints
        raise RecorderError(f"cannot open a Zenoh session ({str(err).split(' at /')[0]})") from None


def install_stop_handlers(stop: threading.Event) -> None:
    def handler(signum, frame):  # noqa: ARG001
        stop.set()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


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


def effective_scenario(
    ref: str, *, dt: float | None = None, duration_s: float | None = None, sample_s: float | None = None
):
    from phalanx.core.scenario import load_scenario

    sc = load_scenario(ref)
    upd = {k: v for k, v in (("dt", dt), ("duration_s", duration_s), ("sample_s", sample_s)) if v is not None}
    if upd:
        sc = sc.model_copy(update={"timing": sc.timing.model_copy(update=upd)})
    return sc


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

    def on_liveliness(self, sample) -> None:
        import zenoh

        self.q.put(("__alive__", (str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT), time.time_ns()))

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


def _design_attachment(rec: Recorder, sc) -> None:
    """Compute the design certificate off the hot path and attach it when ready."""
    try:
        from phalanx.core.design import design

        rec.attach_later(mcapio.ATT_DESIGN, orjson.dumps(design(sc).to_json(), option=orjson.OPT_SERIALIZE_NUMPY))
    except Exception as err:  # noqa: BLE001 - a design failure must not stop the recording
        rec.errors.append(f"design: {err}")
        log.warning("design certificate not attached: %s", err)


def _warm_simulator() -> None:
    """Load the simulator's modules (the scene's metrics import them) off the writer thread."""
    import phalanx.core.simulate  # noqa: F401


def _listings(rec: Recorder, session: Any, run: str, stop: threading.Event) -> None:
    """While the tap waits for an attack's parameters, ask the adversary (off the main thread:
    a query never delays the stop)."""
    while not stop.wait(0.5):
        if rec.tap is not None and len(rec.tap.wanted_attacks):
            listing = _attack_listing(session, run, timeout_s=0.5)
            if listing is not None:
                rec.attack_listing(listing)


def _attack_listing(session: Any, run: str, timeout_s: float = 1.0) -> dict[str, Any] | None:
    """The adversary's attacks, or None when it does not answer (the log then says "parameters unknown")."""
    try:
        return attack_listing(session, run, timeout_s)
    except Exception as err:  # noqa: BLE001 - NoAnswer, BadMessage or a closed session
        log.warning("attack listing: %s", err)
        return None


def record(settings: RecorderSettings) -> int:
    zs = args = settings
    out = Path(settings.out)
    if out.parent and not out.parent.exists():
        raise RecorderError(f"{out}: directory {out.parent} does not exist")
    sc = None
    if args.scenario:
        sc = effective_scenario(args.scenario, dt=args.dt, duration_s=args.duration, sample_s=args.sample)
    stop = threading.Event()
    install_stop_handlers(stop)
    shape = Shape.of(sc) if sc is not None else Shape(dt=args.dt, sample_s=args.sample or 0.01)
    rec = Recorder(
        out,
        zs.run,
        flush_s=args.flush_s,
        chunk_size=args.chunk_size,
        heartbeat=str(args.heartbeat) if args.heartbeat else None,
        tap=FoxgloveTap(zs.run, shape),
    )
    meta = {
        "run": zs.run,
        "version": __version__,
        "recorder": mcapio.LIBRARY,
        "started_ns": str(rec.started_ns),
        "scenario": sc.name if sc is not None else "",
        "dt": "" if args.dt is None else repr(args.dt),
        "duration_s": "" if args.duration is None else repr(args.duration),
        "sample_s": "" if args.sample is None else repr(args.sample),
        "command": " ".join(sys.argv),
    }
    rec.start(meta)
    if sc is not None:
        rec.attach_later(mcapio.ATT_SCENARIO, orjson.dumps(sc.model_dump(mode="json")))
    try:
        with open_session(zs) as session:
            import zenoh

            # a Rust FIFO drained by a thread: Zenoh's receive thread never waits for the interpreter
            # (the design is computed in a thread here; see phalanx.shell.node.drain_thread)
            sub = drain_thread(session, wire.all_keys(zs.run), rec.on_sample, name="recorder-in")
            live = None
            if args.liveliness:
                live = session.liveliness().declare_subscriber(
                    wire.key(zs.run, "alive", "**"),
                    zenoh.handlers.Callback(rec.on_liveliness, indirect=False),
                    history=True,
                )
            token = session.liveliness().declare_token(wire.alive_key(zs.run, "recorder"))
            log.info("recording %s to %s", wire.all_keys(zs.run), out)
            if not args.quiet:
                print(f"recorder: recording {wire.all_keys(zs.run)} to {out}", file=sys.stderr, flush=True)
            designer = None
            if sc is not None:
                designer = threading.Thread(target=_design_attachment, args=(rec, sc), daemon=True)
                designer.start()
            # the scene's metrics import the simulator's: do it now, not on the writer thread at the first sample
            threading.Thread(target=_warm_simulator, daemon=True).start()
            threading.Thread(target=_listings, args=(rec, session, zs.run, stop), name="listing", daemon=True).start()
            while not stop.wait(0.2):
                pass
            if designer is not None and designer.is_alive():
                designer.join(1.0)  # with the linger, within phalanx up's 3 s SIGTERM grace
                if designer.is_alive():
                    rec.errors.append("design: not finished at stop; design.json not attached")
            rec.linger()
            token.undeclare()
            if live is not None:
                live.undeclare()
            sub.undeclare()
    finally:
        rec.stop()
    n = sum(rec.writer.counts.values())
    if not args.quiet:
        print(f"recorder: wrote {n} messages on {len(rec.writer.counts)} keys to {out}", file=sys.stderr)
    return 0


def configure(parser: argparse.ArgumentParser) -> None:
    add_arguments(parser, RecorderSettings)


def run(args: argparse.Namespace) -> int:
    return record(RecorderSettings.from_args(args))
