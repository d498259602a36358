"""The protocol as files: what an implementation in another language needs, from the one
definition of each part.

- ``schemas/<Message>.json`` — the JSON Schema of every message and command
  (:mod:`phalanx.core.wire`'s pydantic models);
- ``keys.json`` — the key table: every key of a run, who writes and who reads it, and which
  message it carries (:data:`phalanx.core.acl.CHANNELS`);
- ``policy_cases.json`` — the realtime input policy's decisions on seeded arrival patterns
  (:mod:`phalanx.core.policy_cases`), for a re-implementation's tests;
- ``version.json`` — the protocol version (:data:`phalanx.core.wire.PROTOCOL_VERSION`) and the
  formats of the design file's parts (the per-tick law: :mod:`phalanx.core.tickmap`).

``phalanx protocol --out DIR`` writes them; ``docs/protocol/`` holds the committed copy (a test
keeps it current) and ``docs/protocol.md`` says what a process of each role must publish and read,
and when.
"""

from __future__ import annotations

import json
from typing import Any

from phalanx.core import acl, wire
from phalanx.core.handoff import FORMAT as DESIGN_FORMAT
from phalanx.core.policy_cases import FORMAT as POLICY_FORMAT
from phalanx.core.policy_cases import policy_cases
from phalanx.core.tickmap import FORMAT as TICKMAP_FORMAT

COMMANDS: tuple[type[wire.Message], ...] = (
    wire.AdversaryCommand,
    wire.AttackSpec,
    wire.NetemCommand,
    wire.ReplayCommand,
    wire.CommandReply,
)


def message_schemas() -> dict[str, dict[str, Any]]:
    """Model name -> JSON Schema, for every message and command."""
    models = [*wire.MESSAGE_TYPES.values(), *COMMANDS]
    return {m.__name__: m.model_json_schema() for m in models}


def key_table() -> list[dict[str, Any]]:
    """Every key of a run (``<run>`` for the run id, ``<i>``/``<k>``/``<role>``/``<id>`` for indices)."""
    rows = []
    for ch in acl.CHANNELS:
        rows.append(
            {
                "key": f"{wire.ROOT}/<run>/{ch.shown}",
                "kind": ch.kind,
                "writers": [{"role": r, "scope": s} for r, s in ch.writers],
                "readers": [{"role": r, "scope": s} for r, s in ch.readers],
                "message": ch.message,
            }
        )
    return rows


def version() -> dict[str, Any]:
    return {
        "protocol": wire.PROTOCOL_VERSION,
        "design_file": DESIGN_FORMAT,
        "tick_map": TICKMAP_FORMAT,
        "policy_cases": POLICY_FORMAT,
        "max_payload_bytes": wire.MAX_PAYLOAD_BYTES,
    }


def protocol_files() -> dict[str, bytes]:
    """Relative path -> contents (JSON, sorted keys, 2-space indent, one newline at the end)."""

    def dump(obj: Any) -> bytes:
        return (json.dumps(obj, indent=2, sort_keys=True, ensure_ascii=False) + "\n").encode()

    out = {f"schemas/{name}.json": dump(schema) for name, schema in sorted(message_schemas().items())}
    out["keys.json"] = dump(key_table())
    out["version.json"] = dump(version())
    out["policy_cases.json"] = dump(policy_cases())
    return out
