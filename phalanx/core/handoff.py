"""A design handed from ``phalanx up`` to the processes: designed once, not once per process.

The payload is plain JSON: every field of every :class:`~phalanx.core.gains.AgentDesign` (arrays
exactly: floats round-trip through JSON's shortest repr, complex arrays as real and imaginary
parts), K0, the certificate, and the hash of the scenario it was computed for. A process that is
handed a design of another scenario (edited since, another preset, another run's file) refuses it
with one line naming the file. Serialised generically from the dataclass fields, so a field added
to the design is handed over without a change here.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Mapping
from typing import Any

import numpy as np
import orjson

from phalanx.core.errors import DesignError
from phalanx.core.gains import AgentDesign, Design
from phalanx.core.graphs import build_graph, classify_topologies
from phalanx.core.scenario import Scenario

FORMAT = "phalanx-design/1"


def scenario_hash(sc: Scenario) -> str:
    """SHA-256 of the scenario's canonical JSON without its timing (a realtime run changes dt,
    not the gains): what a handed-over design must have been computed for."""
    data = sc.model_dump(mode="json")
    data.pop("timing", None)
    return hashlib.sha256(orjson.dumps(data, option=orjson.OPT_SORT_KEYS)).hexdigest()


def _enc(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        if np.iscomplexobj(v):
            return {"__array__": "complex", "real": v.real.tolist(), "imag": v.imag.tolist(), "shape": list(v.shape)}
        return {"__array__": "real", "data": v.tolist(), "shape": list(v.shape)}
    if isinstance(v, dict):
        return {"__dict__": {str(k): _enc(x) for k, x in v.items()}}
    if isinstance(v, tuple):
        return {"__tuple__": [_enc(x) for x in v]}
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return v.item()
    return v


def _dec(v: Any) -> Any:
    if isinstance(v, dict):
        if "__array__" in v:
            shape = tuple(v["shape"])
            if v["__array__"] == "complex":
                return (np.array(v["real"], float) + 1j * np.array(v["imag"], float)).reshape(shape)
            return np.array(v["data"], float).reshape(shape)
        if "__dict__" in v:
            return {k: _dec(x) for k, x in v["__dict__"].items()}
        if "__tuple__" in v:
            return tuple(_dec(x) for x in v["__tuple__"])
    return v


def design_payload(d: Design, *, tick_maps: Mapping[float, dict[str, Any]] | None = None) -> bytes:
    """The JSON bytes of a design for ``--design FILE``; with ``tick_maps`` (dt -> the
    :func:`phalanx.core.tickmap.tick_maps` of the run's method at that dt) also each agent's
    per-tick law as data, for an implementation in another language (keyed ``repr(dt)``)."""
    agents = [{f.name: _enc(getattr(a, f.name)) for f in dataclasses.fields(a)} for a in d.agents]
    cert = d.to_json()["certificate"]
    return orjson.dumps(
        {
            "format": FORMAT,
            "scenario": d.scenario.name,
            "scenario_hash": scenario_hash(d.scenario),
            "method": d.method,
            "K0": _enc(np.asarray(d.K0, float)),
            "agents": agents,
            "certificate": cert,
            # each method's own design step: {method: {agent id: {gain: array}}}
            "tick_maps": {repr(float(dt)): tm for dt, tm in (tick_maps or {}).items()},
            "method_gains": {
                m: {str(i): {k: _enc(np.asarray(v, float)) for k, v in g.items()} for i, g in rows.items()}
                for m, rows in d.method_gains.items()
            },
        },
        option=orjson.OPT_SERIALIZE_NUMPY,
    )


def design_from_payload(data: bytes, sc: Scenario, *, source: str = "--design") -> Design:
    """The design of ``sc`` from :func:`design_payload` bytes; DesignError if it is not one."""
    try:
        obj = orjson.loads(data)
    except orjson.JSONDecodeError as err:
        raise DesignError(f"{source}: not JSON ({err})") from None
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise DesignError(f"{source}: not a Phalanx design file (expected format {FORMAT})")
    want = scenario_hash(sc)
    if obj.get("scenario_hash") != want:
        raise DesignError(
            f"{source}: computed for another scenario ('{obj.get('scenario')}', hash {str(obj.get('scenario_hash'))[:12]}), "
            f"not this '{sc.name}' ({want[:12]}): stale; let `phalanx up` compute it again or drop --design"
        )
    names = {f.name for f in dataclasses.fields(AgentDesign)}
    agents = []
    for a in obj["agents"]:
        missing = names - set(a)
        if missing:
            raise DesignError(
                f"{source}: agent {a.get('id')}: fields {sorted(missing)} missing (written by another version)"
            )
        agents.append(AgentDesign(**{k: _dec(v) for k, v in a.items() if k in names}))
    connected = classify_topologies(sc)
    graphs = {name: build_graph(sc, name) for name in sc.topologies}
    gains = {
        m: {int(i): {k: _dec(v) for k, v in g.items()} for i, g in rows.items()}
        for m, rows in (obj.get("method_gains") or {}).items()
    }
    return Design(
        sc, obj["method"], tuple(agents), _dec(obj["K0"]), graphs, connected, obj.get("certificate") or {}, gains
    )
