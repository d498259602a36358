"""Pure MCAP reading and writing for Phalanx recordings (no Zenoh, no clock, no threads).

Layout of a recording (profile ``phalanx``):

- one channel per key expression, ``message_encoding = json``, the schema of the key's message
  model (``jsonschema`` encoding, named after the model, from :func:`phalanx.core.wire.json_schema`);
  the payload is the received bytes, never re-encoded;
- ``log_time`` = receive time (epoch ns, forced monotonic), ``publish_time`` = the run time ``t``
  of the message (ns), ``sequence`` = its ``tick``;
- a ``<root>/<run>/alive`` channel of liveliness changes (``{"token", "alive"}``), if recorded;
- derived channels ``/phalanx/<run>/scene``, ``/events``, ``/metrics`` (``foxglove.SceneUpdate``,
  ``foxglove.Log``, ``phalanx.Metrics``; :mod:`phalanx.core.foxglove`), computed by the recorder from
  what it received; they are not keys: :meth:`Recording.messages` yields them only when asked,
  the per-key counts leave them out (their own are ``phalanx.derived``), a replay skips them;
- metadata ``phalanx.recording`` (run, software version, start time, scenario name, and the
  run's ``dt``, ``duration_s`` and ``sample_s`` where ``phalanx up`` overrode the scenario's:
  :meth:`Recording.timing_given`) at start, ``phalanx.counts`` (messages per key) and
  ``phalanx.stats`` at finish;
- attachments ``scenario.json`` (the scenario as written, loadable with ``scenario_from_dict``)
  and ``design.json`` (the design certificate at the run's dt, ``phalanx design --json``).

:func:`salvage` rebuilds a readable file from a torn one (a SIGKILLed recorder), and
:func:`recorded_sensor_series` serves the replay attack: an agent's recorded y_i(t) as a function.
"""

from __future__ import annotations

import fnmatch
import io
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, cast

import numpy as np
import orjson
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from phalanx import __version__
from phalanx.core import wire
from phalanx.core.errors import PhalanxError

PROFILE = "phalanx"
LIBRARY = f"phalanx-recorder/{__version__}"
META_RECORDING = "phalanx.recording"
META_COUNTS = "phalanx.counts"
META_STATS = "phalanx.stats"
META_DERIVED = "phalanx.derived"
ATT_SCENARIO = "scenario.json"
ATT_DESIGN = "design.json"
ALIVE_SCHEMA = {
    "title": "Liveliness",
    "type": "object",
    "properties": {"token": {"type": "string"}, "alive": {"type": "boolean"}},
    "required": ["token", "alive"],
}
NS = 1_000_000_000
UINT32 = 2**32 - 1


class RecordingError(PhalanxError):
    """A recording that cannot be read as a Phalanx MCAP file (names the file and the problem)."""


def alive_topic(run: str) -> str:
    return wire.key(run, "alive")


def is_recorded_key(keyexpr: str) -> bool:
    """Data keys are recorded; ``ctl/`` and ``alive/`` keys are not (they are not data)."""
    k = wire.parse_key(keyexpr)
    return not (k is not None and k.kind in ("ctl", "alive"))


def is_derived(topic: str) -> bool:
    """A channel the recorder computed (``/phalanx/<run>/...``), not a received key."""
    return topic.startswith("/" + wire.ROOT + "/")


def stamps_of(payload: bytes) -> tuple[int, int]:
    """(publish_time ns, sequence) from a payload's ``t`` and ``tick``; (0, 0) when absent."""
    try:
        obj = orjson.loads(payload)
    except orjson.JSONDecodeError:
        return 0, 0
    return stamps_of_obj(obj)


def stamps_of_obj(obj: Any) -> tuple[int, int]:
    """:func:`stamps_of` of an already parsed payload."""
    if not isinstance(obj, dict):
        return 0, 0
    t, tick = obj.get("t"), obj.get("tick")
    pub = int(round(t * NS)) if isinstance(t, (int, float)) and 0 <= t < 1e9 else 0
    seq = tick if isinstance(tick, int) and 0 <= tick <= UINT32 else 0
    return pub, seq


# --------------------------------------------------------------------------------------------
# Writing


class RecordingWriter:
    """An MCAP writer that knows Phalanx keys: a channel per key, schemas from the wire models.

    Not thread-safe: one thread owns it (the recorder's writer thread).
    """

    def __init__(self, output: str | Path | IO[bytes], *, chunk_size: int = 1 << 20, compression: str = "zstd"):
        self._own = not hasattr(output, "write")
        self._stream: IO[bytes] = open(cast("str | Path", output), "wb") if self._own else cast(IO[bytes], output)
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self._w = Writer(self._stream, chunk_size=chunk_size, compression=comp)
        self._w.start(profile=PROFILE, library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.counts: Counter[str] = Counter()
        self.derived: Counter[str] = Counter()
        self._last_log_ns = 0
        self.finished = False

    def _schema_id(self, name: str, schema: dict[str, Any]) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._w.register_schema(name=name, encoding="jsonschema", data=orjson.dumps(schema))
            self._schemas[name] = sid
        return sid

    def _channel_id(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            model = wire.model_for_key(topic)
            if topic.endswith("/alive") and topic.count("/") == 2:
                sid = self._schema_id("Liveliness", ALIVE_SCHEMA)
            elif model is not None:
                sid = self._schema_id(model.__name__, wire.json_schema(model))
            else:
                sid = 0  # schemaless JSON
            run = wire.run_of_key(topic) or ""
            cid = self._w.register_channel(topic=topic, message_encoding="json", schema_id=sid, metadata={"run": run})
            self._channels[topic] = cid
        return cid

    def _log_time(self, log_time_ns: int) -> int:
        t = max(int(log_time_ns), self._last_log_ns)  # monotonic, so chunks never overlap
        self._last_log_ns = t
        return t

    def write(
        self,
        topic: str,
        payload: bytes,
        log_time_ns: int,
        *,
        publish_time_ns: int | None = None,
        sequence: int | None = None,
    ) -> None:
        """Write one received payload as is; publish time and sequence from its ``t``/``tick``."""
        if publish_time_ns is None or sequence is None:
            pub, seq = stamps_of(payload)
            publish_time_ns = pub if publish_time_ns is None else publish_time_ns
            sequence = seq if sequence is None else sequence
        self._w.add_message(self._channel_id(topic), self._log_time(log_time_ns), payload, publish_time_ns, sequence)
        self.counts[topic] += 1

    def declare(self, topic: str, schema_name: str, schema: dict[str, Any]) -> None:
        """A derived channel (``/phalanx/<run>/...``) with its own JSON Schema, before its first message."""
        if topic not in self._channels:
            sid = self._schema_id(schema_name, schema)
            k = wire.parse_key(topic.lstrip("/"))  # a derived channel: /phalanx/<run>/...
            run = k.run if k is not None else ""
            self._channels[topic] = self._w.register_channel(
                topic=topic, message_encoding="json", schema_id=sid, metadata={"run": run, "derived": "true"}
            )

    def write_derived(self, topic: str, payload: bytes, log_time_ns: int, publish_time_ns: int, sequence: int) -> None:
        """A message of a declared channel (counted apart from the received keys)."""
        self._w.add_message(self._channels[topic], self._log_time(log_time_ns), payload, publish_time_ns, sequence)
        self.derived[topic] += 1

    def write_liveliness(self, run: str, token: str, alive: bool, log_time_ns: int) -> None:
        lt = self._log_time(log_time_ns)
        self._w.add_message(
            self._channel_id(alive_topic(run)), lt, orjson.dumps({"token": token, "alive": alive}), 0, 0
        )

    def attach(self, name: str, data: bytes, log_time_ns: int, media_type: str = "application/json") -> None:
        lt = self._log_time(log_time_ns)
        self._w.add_attachment(create_time=lt, log_time=lt, name=name, media_type=media_type, data=data)

    def metadata(self, name: str, data: dict[str, Any]) -> None:
        self._w.add_metadata(
            name, {str(k): v if isinstance(v, str) else orjson.dumps(v).decode() for k, v in data.items()}
        )

    def flush(self) -> None:
        """Close the open chunk and push everything to the OS (a SIGKILL then loses nothing older)."""
        self._w.flush()

    def finish(self, stats: dict[str, Any] | None = None) -> None:
        """Write the counts (and stats), the summary and the footer; close the file if we opened it."""
        if self.finished:
            return
        self.finished = True
        self.metadata(META_COUNTS, dict(sorted(self.counts.items())))
        if self.derived:
            self.metadata(META_DERIVED, dict(sorted(self.derived.items())))
        if stats:
            self.metadata(META_STATS, stats)
        self._w.finish()
        self._stream.flush()
        if self._own:
            self._stream.close()


# --------------------------------------------------------------------------------------------
# Reading


@dataclass(frozen=True)
class RecordedMessage:
    topic: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


@dataclass
class Recording:
    """A readable recording: its channels, metadata, attachments and a message iterator."""

    path: Path
    channels: dict[str, Channel]
    schemas: dict[int, Schema]
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    message_count: int
    start_ns: int
    end_ns: int
    counts: dict[str, int] = field(default_factory=dict)
    monotonic: bool = False  # written by RecordingWriter: file order is log-time order

    @property
    def run(self) -> str | None:
        r = self.metadata.get(META_RECORDING, {}).get("run")
        if r:
            return r
        runs = {wire.run_of_key(t) for t in self.channels}
        runs.discard(None)
        return runs.pop() if len(runs) == 1 else None

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / NS if self.message_count else 0.0

    def timing_given(self, name: str) -> float | None:
        """The run's ``dt``, ``duration_s`` or ``sample_s`` as ``phalanx up`` told the recorder
        (None: not given, the attached scenario's own). The scenario is attached as the user
        wrote it, never rewritten with the run's step."""
        v = self.metadata.get(META_RECORDING, {}).get(name, "")
        return float(v) if v else None

    def scenario_dict(self) -> dict[str, Any] | None:
        data = self.attachments.get(ATT_SCENARIO)
        return orjson.loads(data) if data is not None else None

    def design_json(self) -> dict[str, Any] | None:
        data = self.attachments.get(ATT_DESIGN)
        return orjson.loads(data) if data is not None else None

    def messages(
        self,
        *,
        start_ns: int | None = None,
        end_ns: int | None = None,
        topics: list[str] | None = None,
        derived: bool = False,
    ) -> Iterator[RecordedMessage]:
        """Messages in log-time order, in [start_ns, end_ns), on the given topics (exact names).

        Without ``topics``, the derived channels (:func:`is_derived`) are left out unless
        ``derived``: what was received, as the per-key counts count it.
        """
        skip = set() if topics is not None or derived else {t for t in self.channels if is_derived(t)}
        with open(self.path, "rb") as f:
            reader = make_reader(f)
            # our files are log-time monotonic, so chunk order is log-time order and the reader's
            # merge heap (a third of the read time) can be skipped
            it = reader.iter_messages(
                topics=topics, start_time=start_ns, end_time=end_ns, log_time_order=not self.monotonic
            )
            for _sch, ch, m in it:
                if skip and ch.topic in skip:
                    continue
                yield RecordedMessage(ch.topic, m.log_time, m.publish_time, m.sequence, m.data)


def open_recording(path: str | Path) -> Recording:
    """Read a finished recording's summary, metadata and attachments.

    Raises
    ------
    RecordingError
        If the file is missing, not MCAP, or torn (then ``phalanx recover`` can salvage it).
    """
    path = Path(path)
    try:
        f = open(path, "rb")
    except OSError as err:
        raise RecordingError(f"{path}: cannot open ({err.strerror})") from None
    with f:
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
            header = reader.get_header()
            if summary is None:
                raise RecordingError(f"{path}: has no summary (torn file? try `phalanx recover {path} OUT.mcap`)")
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
        except RecordingError:
            raise
        except (McapError, EOFError, ValueError, OSError) as err:
            raise RecordingError(
                f"{path}: not a readable MCAP file ({err.__class__.__name__}: {err}); "
                f"if the recorder was killed, try `phalanx recover {path} OUT.mcap`"
            ) from None
    st = summary.statistics
    channels = {c.topic: c for c in summary.channels.values()}
    counts_meta = metadata.get(META_COUNTS)
    by_id = {c.id: c.topic for c in summary.channels.values()}
    counts = (
        {k: int(v) for k, v in counts_meta.items()}
        if counts_meta is not None
        else {
            by_id[cid]: n
            for cid, n in (st.channel_message_counts.items() if st else [])
            if not is_derived(by_id[cid]) and not by_id[cid].endswith("/alive")
        }
    )
    return Recording(
        path=path,
        channels=channels,
        schemas=dict(summary.schemas),
        metadata=metadata,
        attachments=attachments,
        message_count=st.message_count if st else 0,
        start_ns=st.message_start_time if st else 0,
        end_ns=st.message_end_time if st else 0,
        counts=counts,
        monotonic=header.library.startswith("phalanx-recorder/"),
    )


def topic_filter(globs: list[str] | None) -> Callable[[str], bool]:
    """A predicate on topics: each glob matches the full key or the part after ``phalanx/<run>/``."""
    if not globs:
        return lambda topic: True

    def ok(topic: str) -> bool:
        rest = topic.split("/", 2)[2] if topic.count("/") >= 2 else topic
        return any(fnmatch.fnmatchcase(topic, g) or fnmatch.fnmatchcase(rest, g) for g in globs)

    return ok


# --------------------------------------------------------------------------------------------
# Recovery


@dataclass(frozen=True)
class SalvageResult:
    messages: int
    schemas: int
    channels: int
    attachments: int
    metadata: int
    torn: bool
    error: str | None
    counts: dict[str, int]
    start_ns: int
    end_ns: int


def salvage(src: str | Path | IO[bytes], dst: str | Path | IO[bytes]) -> SalvageResult:
    """Copy every complete record of a (possibly torn) MCAP file into a new, finished file.

    A linear :class:`StreamReader` pass: schemas, channels, messages of every complete chunk,
    attachments and metadata are rewritten; the pass stops at the first torn record. The counts
    metadata is recomputed from the salvaged messages (``phalanx.counts``, with ``recovered``
    in ``phalanx.stats``).
    """
    own = not hasattr(src, "read")
    stream: IO[bytes] = open(cast("str | Path", src), "rb") if own else cast(IO[bytes], src)
    out = Writer(str(dst) if not hasattr(dst, "write") else cast(IO[bytes], dst), compression=CompressionType.ZSTD)
    header_profile = PROFILE
    schema_map: dict[int, int] = {}
    chan_map: dict[int, int] = {}
    chan_topic: dict[int, str] = {}
    counts: Counter[str] = Counter()
    derived: Counter[str] = Counter()
    n_att = n_meta = 0
    started = False
    torn = False
    error: str | None = None
    start_ns = end_ns = 0
    old_counts: dict[str, str] | None = None
    metas: list[Metadata] = []
    try:
        data = stream.read()
    finally:
        if own:
            stream.close()
    reader = StreamReader(io.BytesIO(data), record_size_limit=len(data) + 1)

    def ensure_started() -> None:
        nonlocal started
        if not started:
            out.start(profile=header_profile, library=LIBRARY)
            started = True

    try:
        for rec in reader.records:
            if isinstance(rec, Header):
                header_profile = rec.profile or PROFILE
                ensure_started()
            elif isinstance(rec, Schema):
                ensure_started()
                if rec.id not in schema_map:
                    schema_map[rec.id] = out.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                ensure_started()
                if rec.id not in chan_map:
                    chan_map[rec.id] = out.register_channel(
                        rec.topic, rec.message_encoding, schema_map.get(rec.schema_id, 0), dict(rec.metadata)
                    )
                    chan_topic[rec.id] = rec.topic
            elif isinstance(rec, Message):
                ensure_started()
                cid = chan_map.get(rec.channel_id)
                if cid is None:
                    continue
                out.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                topic = chan_topic[rec.channel_id]
                if is_derived(topic):
                    derived[topic] += 1
                elif not topic.endswith("/alive"):
                    counts[topic] += 1
                if not start_ns:
                    start_ns = rec.log_time
                end_ns = max(end_ns, rec.log_time)
            elif isinstance(rec, Attachment):
                ensure_started()
                out.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
                n_att += 1
            elif isinstance(rec, Metadata):
                ensure_started()
                if rec.name == META_COUNTS:
                    old_counts = dict(rec.metadata)
                    continue
                if rec.name in (META_STATS, META_DERIVED):
                    continue
                metas.append(rec)
    except Exception as err:  # noqa: BLE001 - any decoding failure marks the tear
        torn = True
        error = f"{err.__class__.__name__}: {err}"
    ensure_started()
    for m in metas:
        out.add_metadata(m.name, dict(m.metadata))
        n_meta += 1
    out.add_metadata(META_COUNTS, {k: str(v) for k, v in sorted(counts.items())})
    if derived:
        out.add_metadata(META_DERIVED, {k: str(v) for k, v in sorted(derived.items())})
    out.add_metadata(
        META_STATS,
        {
            "recovered": "true",
            "torn": "true" if torn else "false",
            "recorded_counts_present": "true" if old_counts is not None else "false",
        },
    )
    out.finish()
    return SalvageResult(
        messages=sum(counts.values()),
        schemas=len(schema_map),
        channels=len(chan_map),
        attachments=n_att,
        metadata=n_meta,
        torn=torn,
        error=error,
        counts=dict(counts),
        start_ns=start_ns,
        end_ns=end_ns,
    )


# --------------------------------------------------------------------------------------------
# Replay attack: an agent's recorded sensor stream as a function of time


@dataclass(frozen=True)
class SensorSeries:
    """y_recorded(offset_s + τ) by zero-order hold over the recorded samples, looped if asked.

    ``times`` are the recorded run times t of agent ``agent``'s :class:`~phalanx.core.wire.SensorMsg`
    (sorted, unique ticks), ``values`` the y's. Called with τ (scalar or array, seconds since the
    attack started) it returns shape ``τ.shape + (p,)``.
    """

    agent: int
    times: np.ndarray
    values: np.ndarray
    offset_s: float = 0.0
    loop: bool = True

    @property
    def p(self) -> int:
        return int(self.values.shape[1])

    @property
    def span_s(self) -> float:
        return float(self.times[-1] - self.times[0])

    def __call__(self, tau: np.ndarray | float) -> np.ndarray:
        tau = np.asarray(tau, dtype=float)
        t0 = self.times[0]
        pos = t0 + self.offset_s + tau
        if self.loop and self.span_s > 0:
            # period = span + one sample step, so the last sample is held as long as the others
            step = float(np.median(np.diff(self.times))) if self.times.size > 1 else 0.0
            period = self.span_s + step
            pos = t0 + np.mod(pos - t0, period)
        idx = np.searchsorted(self.times, pos + 1e-9, side="right") - 1
        idx = np.clip(idx, 0, self.times.size - 1)
        held: np.ndarray = self.values[idx]
        return held


def recorded_sensor_series(path: str | Path, agent: int, offset_s: float = 0.0, loop: bool = True) -> SensorSeries:
    """Load agent ``agent``'s recorded sensor stream (``.../sensor/<agent>``) from an MCAP file.

    Raises
    ------
    RecordingError
        If the file cannot be read or holds no valid sensor message of that agent.
    """
    if not (isinstance(offset_s, (int, float)) and np.isfinite(offset_s) and offset_s >= 0):
        raise RecordingError(f"offset_s must be a finite number >= 0, got {offset_s!r}")
    rec = open_recording(path)
    topics = [
        t
        for t in rec.channels
        if (k := wire.parse_key(t)) is not None and (k.kind, k.rest) == ("sensor", (str(agent),))
    ]
    if not topics:
        raise RecordingError(f"{path}: no sensor stream of agent {agent} (channels: .../sensor/<id>)")
    by_tick: dict[int, tuple[float, list[float]]] = {}
    for m in rec.messages(topics=topics):
        try:
            msg = wire.decode(m.data, wire.SensorMsg)
        except wire.BadMessage:
            continue
        if msg.agent == agent:
            by_tick[msg.tick] = (msg.t, msg.y)
    if not by_tick:
        raise RecordingError(f"{path}: agent {agent}'s sensor channel holds no valid SensorMsg")
    ticks = sorted(by_tick)
    times = np.array([by_tick[k][0] for k in ticks], float)
    values = np.array([by_tick[k][1] for k in ticks], float)
    if offset_s > times[-1] - times[0] and not loop:
        raise RecordingError(f"offset_s = {offset_s} is past the end of the recording ({times[-1] - times[0]:.3f} s)")
    return SensorSeries(agent=agent, times=times, values=values, offset_s=float(offset_s), loop=loop)
