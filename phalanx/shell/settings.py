"""Every setting of every Phalanx process, declared once.

One pydantic-settings hierarchy: :class:`ZenohSettings` (how to reach the swarm) ⊂
:class:`RunSettings` (which run) ⊂ :class:`NodeSettings` (a swarm process: scenario, clock,
timeouts) ⊂ one class per role (:class:`AgentSettings`, :class:`LeaderSettings`, ...). From each
field come, in one place, its command-line flag, its environment variable (``PHALANX_<NAME>``), its
default and its help line; :func:`add_arguments` builds the argparse flags, :meth:`Settings.from_args`
resolves them, :meth:`Settings.argv` turns a settings object back into the flags of a child process
(``phalanx up`` starts every process from the same models).

Precedence, highest first: command-line flags, ``PHALANX_*`` environment variables, the
``--config FILE`` (YAML or JSON, keys are the field names), the defaults. Zenoh's own options come
from ``--zenoh-config FILE`` (a Zenoh JSON5 config), applied before the flags (:mod:`phalanx.shell.node`).

Why not pydantic-settings' own CLI source: it cannot put each setting's environment name in
``--help``, and it exits with its own multi-line messages; here a bad value is one line naming the
flag and the variable (``--rate (PHALANX_RATE): must be > 0``), exit code 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import types
import typing
from pathlib import Path
from typing import Any, ClassVar, Literal

import yaml
from pydantic import Field, ValidationError, field_validator
from pydantic.fields import FieldInfo
from pydantic.json_schema import JsonDict
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

from phalanx.core import wire
from phalanx.core.errors import PhalanxError
from phalanx.core.policy import INPUT_WAIT
from phalanx.core.scenario import error_message

ENV_PREFIX = "PHALANX_"


class SettingsError(PhalanxError):
    """A bad flag, environment variable or config file (one line, exit 2)."""


def setting(
    default: Any = None,
    help: str = "",
    *,
    flag: str | None = None,
    positional: bool = False,
    metavar: str | None = None,
    cli: bool = True,
    **kw: Any,
) -> Any:
    """A settings field with its command-line form (``flag`` defaults to ``--field-name``)."""
    extra: JsonDict = {"flag": flag, "positional": positional, "metavar": metavar, "cli": cli}
    return Field(default, description=help, json_schema_extra=extra, **kw)


class _ConfigFile(PydanticBaseSettingsSource):
    """``--config FILE`` (or ``PHALANX_CONFIG``): YAML/JSON with field names as keys."""

    def __init__(self, settings_cls: type[BaseSettings], path: str | None):
        super().__init__(settings_cls)
        self.path = path

    def get_field_value(self, field: FieldInfo, field_name: str) -> tuple[Any, str, bool]:  # pragma: no cover - unused
        return None, field_name, False

    def __call__(self) -> dict[str, Any]:
        if not self.path:
            return {}
        p = Path(self.path)
        try:
            text = p.read_text()
        except OSError as err:
            raise SettingsError(f"--config {p}: cannot read ({err.strerror or err})") from None
        try:
            data = json.loads(text) if p.suffix.lower() == ".json" else yaml.safe_load(text)
        except (json.JSONDecodeError, yaml.YAMLError) as err:
            raise SettingsError(
                f"--config {p}: not valid {'JSON' if p.suffix.lower() == '.json' else 'YAML'} ({str(err).splitlines()[0]})"
            ) from None
        if data is None:
            return {}
        if not isinstance(data, dict):
            raise SettingsError(f"--config {p}: expected a mapping of setting names to values")
        fields = self.settings_cls.model_fields
        for k in data:
            name = str(k).replace("-", "_")
            if name not in fields:
                known = ", ".join(sorted(n for n, f in fields.items() if _meta(f)["cli"]))
                raise SettingsError(f"--config {p}: unknown setting '{k}' (settings: {known})")
        return {str(k).replace("-", "_"): v for k, v in data.items()}


def _meta(f: FieldInfo) -> dict[str, Any]:
    extra = f.json_schema_extra if isinstance(f.json_schema_extra, dict) else {}
    return {
        "flag": extra.get("flag"),
        "positional": bool(extra.get("positional")),
        "metavar": extra.get("metavar"),
        "cli": extra.get("cli", True),
    }


def flag_of(name: str, f: FieldInfo) -> str:
    return _meta(f)["flag"] or "--" + name.replace("_", "-")


def env_of(name: str) -> str:
    return ENV_PREFIX + name.upper()


class Settings(BaseSettings):
    """Base of every settings class: flags > ``PHALANX_*`` environment > ``--config`` file > defaults."""

    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, extra="forbid", frozen=True, validate_default=True)

    # which config file to read, set by from_args for the duration of one construction
    _config_path: ClassVar[str | None] = None

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        path = Settings._config_path or os.environ.get(ENV_PREFIX + "CONFIG") or None
        return init_settings, env_settings, _ConfigFile(settings_cls, path)

    # ---- building ------------------------------------------------------------------------
    @classmethod
    def from_args(cls, args: argparse.Namespace | dict[str, Any]) -> typing.Self:
        """The settings given as flags (an argparse namespace from :func:`add_arguments`), with the
        environment, the config file and the defaults for the rest; errors as one line."""
        given = dict(vars(args)) if isinstance(args, argparse.Namespace) else dict(args)
        given = {k: v for k, v in given.items() if k in cls.model_fields}
        return cls.build(**given)

    @classmethod
    def build(cls, **given: Any) -> typing.Self:
        """Construct with ``given`` as the highest-priority values; errors as one line."""
        Settings._config_path = given.get("config") and str(given["config"])
        try:
            return cls(**given)
        except ValidationError as err:
            first = err.errors()[0]
            name = str(first["loc"][0]) if first["loc"] else ""
            f = cls.model_fields.get(name)
            msg = "is required" if first["type"] == "missing" else error_message(first)
            if f is None or not _meta(f)["cli"]:
                raise SettingsError(f"{env_of(name) if name else 'settings'}: {msg}") from None
            if _meta(f)["positional"]:
                raise SettingsError(f"{name.upper()}: {msg}") from None
            raise SettingsError(f"{flag_of(name, f)} {msg} (or env {env_of(name)})") from None
        finally:
            Settings._config_path = None

    # ---- back to flags -------------------------------------------------------------------
    def argv(self, *, only: set[str] | None = None) -> list[str]:
        """The flags that reproduce this object's explicitly set values (positionals first)."""
        pos: list[str] = []
        out: list[str] = []
        for name, f in type(self).model_fields.items():
            m = _meta(f)
            if not m["cli"] or (only is not None and name not in only):
                continue
            value = getattr(self, name)
            if name not in self.model_fields_set and value == f.default:
                continue
            if value is None or (value == "" and f.default == ""):
                continue  # an empty value is the default, and would not survive a shell
            if m["positional"]:
                pos.append(str(value))
                continue
            flag = flag_of(name, f)
            if isinstance(value, bool):
                out.append(flag if value else "--no-" + flag[2:])
            elif isinstance(value, (list, tuple)):
                for v in value:
                    out += [flag, str(v)]
            elif isinstance(value, float):
                out += [flag, repr(value)]
            else:
                out += [flag, str(value)]
        return pos + out

    def values(self, *, fields_of: type[Settings]) -> dict[str, Any]:
        """This object's explicitly set values that the class ``fields_of`` also has."""
        return {k: getattr(self, k) for k in self.model_fields_set if k in fields_of.model_fields}


def _scalar(tp: Any) -> Any:
    """The non-None type of an annotation (``float | None`` -> float)."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return _scalar(args[0])
        return args
    return tp


def add_arguments(parser: argparse.ArgumentParser, cls: type[Settings]) -> None:
    """One flag (or positional) per field of ``cls``; the help says its variable and default."""
    for name, f in cls.model_fields.items():
        m = _meta(f)
        if not m["cli"]:
            continue
        tp = _scalar(f.annotation)
        kw: dict[str, Any] = {"default": argparse.SUPPRESS}
        default = "" if f.is_required() else f" (default: {f.default})" if f.default not in (None, "") else ""
        kw["help"] = f"{f.description or ''}{default}; env {env_of(name)}".replace("%", "%%")
        if m["metavar"]:
            kw["metavar"] = m["metavar"]
        if typing.get_origin(tp) is Literal:
            kw["choices"] = list(typing.get_args(tp))
        elif tp is bool:
            kw["action"] = argparse.BooleanOptionalAction
        elif typing.get_origin(tp) is list:
            kw["action"] = "append"
        elif tp in (int, float):
            kw["type"] = tp
        if m["positional"]:
            kw.pop("default")
            kw["help"] = f.description or name
            if not f.is_required():
                kw["nargs"] = "?"
                kw["default"] = argparse.SUPPRESS
            parser.add_argument(name, **kw)
        else:
            parser.add_argument(flag_of(name, f), dest=name, **kw)


def _positive(name: str, v: Any) -> Any:
    if isinstance(v, (int, float)) and not isinstance(v, bool) and not (math.isfinite(v) and v > 0):
        raise ValueError(f"must be a positive number, got {v}")
    return v


def _parse_rate(v: Any) -> Any:
    """A rate flag: a positive number of Hz, 'auto' or nothing."""
    if isinstance(v, str) and v.strip().lower() == "auto":
        return "auto"
    if v is None:
        return v
    try:
        r = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"must be a positive number of Hz or 'auto', got {v!r}") from None
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"must be a positive number, got {r}")
    return r


def _parse_epoch(v: str) -> str:
    if v not in ("auto", "now", ""):
        try:
            float(v)
        except ValueError:
            raise ValueError(f"must be unix seconds, 'now' or 'auto', got {v!r}") from None
    return v


# --------------------------------------------------------------------------------------------
# The hierarchy


class ZenohSettings(Settings):
    """How a process reaches the swarm over Zenoh."""

    zenoh_connect: str = setting(
        "",
        "Zenoh endpoints to connect to, comma-separated (e.g. tcp/10.0.0.1:7447)",
        flag="--connect",
        metavar="EP[,EP]",
    )
    zenoh_listen: str = setting(
        "",
        "Zenoh endpoints to listen on, comma-separated (default: tcp/127.0.0.1:0 when connecting)",
        flag="--listen",
        metavar="EP[,EP]",
    )
    zenoh_mode: Literal["peer", "client", "router"] = setting("peer", "Zenoh session mode")
    zenoh_config: Path | None = setting(None, "a Zenoh JSON5 config file, applied before the flags", metavar="FILE")
    secure: Path | None = setting(
        None,
        "a directory from `phalanx certs`: TLS endpoints only (tls/...), mutual "
        "authentication by this process's certificate, per-identity access control",
        metavar="DIR",
    )

    @property
    def connect(self) -> list[str]:
        return [e.strip() for e in self.zenoh_connect.split(",") if e.strip()]

    @property
    def listen(self) -> list[str]:
        return [e.strip() for e in self.zenoh_listen.split(",") if e.strip()]

    @field_validator("zenoh_config")
    @classmethod
    def _zenoh_file(cls, v: Path | None) -> Path | None:
        if v is not None and not v.is_file():
            raise ValueError(f"no such file: {v}")
        return v

    @field_validator("secure")
    @classmethod
    def _secure_dir(cls, v: Path | None) -> Path | None:
        if v is not None and not v.is_dir():
            raise ValueError(f"no such directory: {v} (make it with `phalanx certs {v}`)")
        return v


class RunSettings(ZenohSettings):
    """Which run a process belongs to: every key lives under ``phalanx/<run>/``."""

    run: str = setting(wire.DEFAULT_RUN, "run id: every key lives under phalanx/<run>/")
    config: Path | None = setting(
        None, "Phalanx settings file (YAML or JSON; keys are these settings' names)", metavar="FILE"
    )
    heartbeat: Path | None = setting(None, "touch FILE every second (container healthchecks)", metavar="FILE")

    @field_validator("run")
    @classmethod
    def _run(cls, v: str) -> str:
        wire.key(v)  # raises ValueError naming what is wrong
        return v


class NodeSettings(RunSettings):
    """A process of the swarm: its scenario, clock and timeouts (shared by every role and by up)."""

    scenario: str = setting(..., "preset name or .yaml/.json scenario file", positional=True)
    mode: Literal["lockstep", "realtime"] = setting(
        "lockstep", "lockstep: deterministic virtual time; realtime: the wall clock"
    )
    rate: float | Literal["auto"] | None = setting(
        None,
        "realtime tick rate, Hz (default 1/dt), or 'auto': a short lockstep probe of the swarm's own message "
        "path decides, at 0.15 of the tick rate it sustains (realtime keeps ~0.3 of it; 2x headroom)",
    )
    duration: float | None = setting(None, "stop after this much run time, s (default: run on)")
    method: str | None = setting(
        None,
        "controller method: an installed one (`phalanx components`) or module:Class (default: the scenario's)",
    )
    sample: float | None = setting(
        None,
        "telemetry and attack-truth period, s (default: the scenario's sample_s); "
        "the --json, the recording and the dashboard sample on it",
        metavar="S",
    )
    design: Path | None = setting(
        None, "the design JSON `phalanx up` computed for this scenario (computed here when not given)", metavar="FILE"
    )
    epoch: str = setting(
        "auto", "realtime: shared time origin, unix seconds; 'auto' takes it from `phalanx up`, 'now' this clock"
    )
    await_for: str = setting(
        "",
        "wait for these liveliness tokens (role/id, comma-separated) before the first message, at most --start-timeout",
        flag="--await",
        metavar="ROLE/ID[,..]",
    )
    tick_timeout: float = setting(
        5.0, "lockstep: a missing input counts as dropped after this long, s (a dead process is noticed at once)"
    )
    sensor_timeout: float | None = setting(
        None, "fall back to the raw sensor after this long without y^c, s (default: 1 in realtime, 5 in lockstep)"
    )
    start_timeout: float = setting(120.0, "wait this long for the other processes at start, s")
    seed: int | None = setting(None, "seed of netem's loss/jitter draws (default: the scenario's)")
    switch_interval_s: float = setting(
        0.0002,
        "Python's thread switch interval, s: how long a busy main thread may hold "
        "the interpreter from Zenoh's receive thread",
    )

    @field_validator("duration", "sample", "tick_timeout", "sensor_timeout", "start_timeout", "switch_interval_s")
    @classmethod
    def _pos(cls, v: float | None, info: Any) -> float | None:
        return _positive(info.field_name, v)

    @field_validator("rate", mode="before")
    @classmethod
    def _rate(cls, v: Any) -> Any:
        return _parse_rate(v)

    @property
    def probing(self) -> bool:
        """Realtime at ``--rate auto``: a lockstep probe first, then the rate `phalanx up` picks."""
        return self.mode == "realtime" and self.rate == "auto"

    @field_validator("epoch")
    @classmethod
    def _epoch(cls, v: str) -> str:
        return _parse_epoch(v)

    @property
    def externals(self) -> list[tuple[str, str]]:
        """``--external`` as (role, id) pairs (``phalanx up``: the processes run by the user)."""
        out = []
        for item in getattr(self, "external", "").split(","):
            item = item.strip()
            if item:
                role, _, ident = item.partition("/")
                out.append((role, ident or "0"))
        return out

    @property
    def awaited(self) -> list[tuple[str, str]]:
        out = []
        for item in self.await_for.split(","):
            item = item.strip()
            if item:
                role, _, ident = item.partition("/")
                out.append((role, ident or "0"))
        return out


class AgentSettings(NodeSettings):
    """One follower process (``python -m agents``)."""

    id: int = setting(..., "which follower of the scenario")
    hold_innovation: bool = setting(
        True,
        "realtime: on a tick without a fresh y^c, hold the newest innovation "
        "(y^c(j) − ŷ(j)) for up to 20 ms instead of predicting only",
    )
    input_wait: float = setting(
        INPUT_WAIT,
        "realtime: how long a tick waits for its y^c(k) and its neighbours' delivery, as a share of "
        "the period (0..1; the rest is for the step and the sends)",
        gt=0.0,
        lt=1.0,
    )


class LeaderSettings(NodeSettings):
    """One leader process (``python -m leader``)."""

    id: int = setting(..., "which leader of the scenario")


class NetemSettings(NodeSettings):
    """The network emulator (``python -m netem``)."""


class AdversarySettings(NodeSettings):
    """The FDI adversary (``python -m adversary``)."""


# ``phalanx up --layout auto``: a Zenoh router star above this many processes, a peer mesh at or below
# it. Measured on 2 cores (bench/bench_processes.py, scale): the mesh's per-link keep-alives grow as
# processes^2 and at 48 agents starve the processes past their lease; the star costs one more hop
# per message, and at 6 agents it ran as fast as the mesh (245 vs 224 ticks/s, one run).
STAR_ABOVE = 16


class UpSettings(NodeSettings):
    """``phalanx up``: the whole swarm, supervised. Its NodeSettings are handed to every child."""

    json_out: Path | None = setting(
        None,
        "write the `phalanx simulate --json` object of the run (and its realtime health)",
        flag="--json",
        metavar="FILE",
    )
    record: Path | None = setting(None, "also record the run to this MCAP file", metavar="OUT.mcap")
    dashboard: bool | None = setting(None, "start the dashboard (default: when available)")
    host: str = setting("127.0.0.1", "dashboard bind address")
    port: int = setting(8000, "dashboard port (0: any free one)")
    https: bool = setting(False, "the dashboard serves HTTPS with the dashboard certificate of --secure DIR")
    insecure_http: bool = setting(
        False, "with --secure, the dashboard serves plain HTTP on a non-loopback --host anyway"
    )
    quiet: bool = setting(False, "no progress line")
    foxglove: bool = setting(False, "also start the Foxglove WebSocket bridge (phalanx foxglove) on 127.0.0.1")
    foxglove_port: int = setting(8765, "the Foxglove bridge's port (0: any free one)")
    external: str = setting(
        "",
        "processes you run yourself (a device, a program in another language): role/id, comma-separated, e.g. "
        "agent/3,agent/5; up starts the others, prints what each external one must run, and waits for it",
        metavar="ROLE/ID[,..]",
    )
    design_file: Path | None = setting(
        None,
        "write the design handed to the processes here (default: a temporary file; with --external, "
        "./phalanx-design-<run>.json) — it holds each agent's per-tick law (docs/protocol.md)",
        metavar="FILE",
    )
    native: str = setting(
        "",
        "'agents': every follower runs as the native agent (native/agent, phalanx-agent: the design file's "
        "per-tick law in Rust; built by scripts/setup.sh --native; linear methods only)",
        metavar="agents",
    )
    on_failure: Literal["stop", "continue", "restart"] = setting(
        "stop",
        "a process that dies by itself: stop the swarm (the run is not valid), let it continue without it, or "
        "restart it (faults asked for on purpose, POST /api/faults or ctl/up, are not failures)",
    )
    on_overrun: Literal["continue", "stop"] = setting(
        "continue",
        "realtime: what a process's overrun alarm does to the run: continue (the run ends invalid, exit 3) or "
        "stop it at once (exit 3; no invalid data recorded past the first overrun)",
    )

    layout: Literal["auto", "mesh", "star"] = setting(
        "auto",
        "the embedded Zenoh topology: mesh (every process a peer of every other: one hop, but each link's "
        f"keep-alives cost O(processes^2)), star (up is a Zenoh router, every child its client) or auto "
        f"(star above {STAR_ABOVE} processes, else mesh); only without --connect/--listen",
    )

    @field_validator("native")
    @classmethod
    def _native(cls, v: str) -> str:
        if v not in ("", "agents"):
            raise ValueError(f"must be 'agents' (the followers as native/agent's phalanx-agent), got {v!r}")
        return v


class DashboardSettings(RunSettings):
    """The dashboard and REST API (``python -m dashboard``)."""

    scenario: str = setting(..., "preset name or .yaml/.json file of the running swarm", positional=True)
    host: str = setting("127.0.0.1", "bind address (127.0.0.1: this machine only)")
    port: int = setting(8000, "port (0: any free one; the address is printed)")
    mode: Literal["lockstep", "realtime"] | None = setting(None, "how the run is clocked (display only)")
    sample: float = setting(0.02, "series sample period, run seconds", metavar="S")
    token: str = setting("", "bearer token of the mutating REST calls (generated and printed when empty)", cli=False)
    https: bool = setting(False, "serve HTTPS with the dashboard certificate of --secure DIR (or --tls-cert/--tls-key)")
    tls_cert: Path | None = setting(None, "HTTPS certificate (PEM); implies --https", metavar="FILE")
    tls_key: Path | None = setting(None, "HTTPS private key (PEM) of --tls-cert", metavar="FILE")
    insecure_http: bool = setting(
        False,
        "with --secure, serve plain HTTP on a non-loopback --host anyway (the bearer "
        "token then crosses the network in clear)",
    )

    @field_validator("sample")
    @classmethod
    def _pos(cls, v: float, info: Any) -> float:
        _positive(info.field_name, v)
        return v


class RecorderSettings(RunSettings):
    """The recorder (``python -m recorder``)."""

    out: Path = setting(..., "the MCAP file to write", positional=True)
    scenario: str | None = setting(
        None, "store this scenario and its design certificate in the file (needed by report)", metavar="NAME_OR_FILE"
    )
    dt: float | None = setting(None, "the run's dt if it overrides the scenario's")
    duration: float | None = setting(None, "the run's duration if it overrides the scenario's")
    sample: float | None = setting(None, "the run's sample period if it overrides the scenario's")
    flush_s: float = setting(0.5, "flush period, s, at most 1")
    chunk_size: int = setting(1 << 20, "MCAP chunk size, bytes")
    liveliness: bool = setting(True, "record liveliness changes")
    quiet: bool = setting(False, "no messages on stderr")

    @field_validator("flush_s")
    @classmethod
    def _flush(cls, v: float) -> float:
        if not (0 < v <= 1.0):
            raise ValueError(f"must be in (0, 1], got {v}")
        return v

    @field_validator("dt", "duration", "sample")
    @classmethod
    def _pos(cls, v: float | None, info: Any) -> float | None:
        return _positive(info.field_name, v)


class FoxgloveSettings(RunSettings):
    """The Foxglove WebSocket bridge (``python -m bridge``, ``phalanx foxglove``)."""

    scenario: str | None = setting(
        None,
        "the running swarm's preset or scenario file, or a recording (.mcap) that holds "
        "it (default: learn the swarm from its messages)",
        metavar="NAME_OR_FILE",
    )
    foxglove_host: str = setting(
        "127.0.0.1", "bind address (127.0.0.1: this machine only)", flag="--host", metavar="HOST"
    )
    foxglove_port: int = setting(
        8765, "WebSocket port (0: any free one; the address is printed)", flag="--port", metavar="PORT"
    )
    sample: float | None = setting(
        None, "draw the scene on this sample period, s (default: the scenario's, else 0.01)", metavar="S"
    )
    layout: Path | None = setting(
        None,
        "write the Foxglove/Lichtblick layout of --run (the followers of --scenario) to FILE and exit",
        metavar="FILE",
    )
    quiet: bool = setting(False, "no messages on stderr")

    @field_validator("foxglove_port")
    @classmethod
    def _port(cls, v: int) -> int:
        if not 0 <= v <= 65535:
            raise ValueError(f"must be a port number 0..65535, got {v}")
        return v

    @field_validator("sample")
    @classmethod
    def _pos(cls, v: float | None, info: Any) -> float | None:
        return _positive(info.field_name, v)


class ReplaySettings(ZenohSettings):
    """``phalanx replay``: a recording back onto Zenoh, under a run id of its own."""

    file: Path = setting(..., "an MCAP recording", positional=True)
    replay_run: str = setting(
        "",
        "run id to publish under (default: the first free replay-<n>; never the live run's PHALANX_RUN)",
        flag="--run",
    )
    config: Path | None = setting(
        None, "Phalanx settings file (YAML or JSON; keys are these settings' names)", metavar="FILE"
    )
    heartbeat: Path | None = setting(None, "rewrite FILE with a JSON status line every second", metavar="FILE")
    speed: str = setting("1", "speed factor > 0 (2: twice the recorded pace), or 'max' (as fast as possible)")
    loop: bool = setting(False, "start over at the end")
    start: float | None = setting(None, "begin S seconds into the recording", metavar="S")
    end: float | None = setting(None, "stop S seconds into the recording", metavar="S")
    topics: list[str] | None = setting(
        None,
        "replay only keys matching GLOB (full key or after phalanx/<run>/; repeat or comma-separate)",
        metavar="GLOB",
    )
    paused: bool = setting(False, "start paused (resume by key or REST)")
    progress: bool = setting(True, "a progress bar on a terminal")
    stats_json: Path | None = setting(None, "write counts and lateness here at the end", metavar="FILE")
    wait_s: float = setting(0.0, "wait this long after opening the session (discovery)")

    @field_validator("replay_run")
    @classmethod
    def _run(cls, v: str) -> str:
        if v:
            wire.key(v)
        return v

    @field_validator("speed")
    @classmethod
    def _speed(cls, v: str) -> str:
        if v.strip().lower() in ("max", "inf", "0"):
            return "max"
        try:
            r = float(v)
        except ValueError:
            r = math.nan
        if not (math.isfinite(r) and r > 0):
            raise ValueError(f"must be a positive number or 'max', got {v!r}")
        return v

    @property
    def speed_factor(self) -> float:
        return math.inf if self.speed == "max" else float(self.speed)

    def on_run(self, run: str) -> RunSettings:
        """The replay's node settings: its Zenoh settings on ``run`` (no heartbeat: the replay's
        ``--heartbeat`` is a JSON status of its own)."""
        zs = {k: getattr(self, k) for k in ZenohSettings.model_fields}
        given = (self.model_fields_set & set(ZenohSettings.model_fields)) | {"run"}
        return RunSettings.model_construct(_fields_set=given, **zs, run=run, config=None, heartbeat=None)


class RouterSettings(RunSettings):
    """``phalanx router`` (the image's ``phalanx-zenoh-router``): a Zenoh router for deployments
    without ``phalanx up`` that also starts realtime runs (epoch, and the ``--rate auto`` probe)."""

    zenoh_mode: Literal["peer", "client", "router"] = setting("router", "Zenoh session mode")
    zenoh_listen: str = setting(
        "tcp/0.0.0.0:7447", "Zenoh endpoints to listen on, comma-separated", flag="--listen", metavar="EP[,EP]"
    )
    scenario: str | None = setting(
        None,
        "the run's scenario: the epoch is fixed once every process of it is alive (else --epoch-delay after start)",
        metavar="NAME_OR_FILE",
    )
    mode: Literal["lockstep", "realtime"] = setting("realtime", "lockstep runs need no epoch: only route")
    rate: float | Literal["auto"] | None = setting(
        None,
        "the run's realtime rate, Hz, or 'auto' (needs --scenario): "
        "time the processes' lockstep probe and pick 0.15 of its rate",
    )
    epoch: str = setting("auto", "a fixed epoch, unix seconds ('auto': when the run's processes are alive)")
    epoch_delay: float = setting(90.0, "without --scenario: the epoch is this long after start, s")
    no_epoch: bool = setting(False, "route only; publish no epoch")
    start_timeout: float = setting(600.0, "give up waiting for the run's processes after this long, s")

    @field_validator("rate", mode="before")
    @classmethod
    def _rate(cls, v: Any) -> Any:
        return _parse_rate(v)

    @field_validator("epoch")
    @classmethod
    def _epoch(cls, v: str) -> str:
        return _parse_epoch(v)


ROLE_SETTINGS: dict[str, type[NodeSettings]] = {
    "agent": AgentSettings,
    "leader": LeaderSettings,
    "netem": NetemSettings,
    "adversary": AdversarySettings,
}
