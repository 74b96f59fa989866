"""The schema of session files: the format versions, the MCAP profile, the topics and each channel's JSON Schema.

docs/exploration.md describes each channel; :mod:`exploration.recording` writes session files,
:mod:`exploration.recording_reader` reads them.
"""

from __future__ import annotations

from typing import Any

FORMAT_VERSION = 2
#: formats this version reads; 1 has no checksums (its damage is found only where records cannot be read)
READABLE_FORMATS = (1, 2)
PROFILE = "vtac-exploration"
VERTEX_DONE = "/exploration/vertex_done"
RECOGNITION = "/exploration/recognition"
RECORD_HEADER = 9  # opcode (1 byte) and record length (8 bytes) before every record
MESSAGE_HEADER = 22  # channel id, sequence, log time, publish time before a message's data

_MATRIX4 = {"type": "array", "items": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4}}
_VECTOR = {"type": "array", "items": {"type": "number"}}
_ARM_STATE = {
    "type": "object",
    "description": "ArmState: what the arm measured. Metres, newtons, seconds (arm clock).",
    "properties": {
        "time_s": {"type": "number"},
        "T_base_ee": _MATRIX4,
        "wrench": _VECTOR,
        "T_base_ee_commanded": _MATRIX4,
        "host_time_ns": {"type": "integer"},
        "fault": {"type": ["string", "null"]},
    },
    "required": ["time_s", "T_base_ee", "wrench", "T_base_ee_commanded"],
}

# topic -> (schema name, JSON Schema); docs/exploration.md describes each channel.
CHANNELS: dict[str, tuple[str, dict[str, Any]]] = {
    "/session/config": (
        "vtac.SessionStart",
        {
            "type": "object",
            "description": "First message of every file: configuration, plan, devices, segment of the session.",
            "properties": {
                "format_version": {"type": "integer"},
                "segment": {"type": "integer", "description": "0 for a new session, n for its n-th resumption"},
                "first_vertex": {"type": "integer", "description": "plan index this segment starts at"},
                "wall_time": {"type": "string", "description": "ISO 8601 UTC start time"},
                "config": {"type": "object"},
                "plan": {"type": "object"},
                "T_ee_skin": _MATRIX4,
                "skin": {"type": "object", "description": "identity and transport of the skin"},
                "arm": {"type": "object", "description": "type and safety limits of the arm"},
                "world": {"type": ["object", "null"], "description": "simulated world set-up, when simulated"},
            },
            "required": ["format_version", "segment", "first_vertex", "config", "plan"],
        },
    ),
    "/session/calibration": (
        "vtac.Calibration",
        {
            "type": "object",
            "description": "Calibration in use: source file and its content, module positions used for points.",
            "properties": {
                "serial_number": {"type": ["string", "null"]},
                "source": {"type": ["string", "null"]},
                "content": {"type": ["string", "null"], "description": "the calibration file verbatim"},
                "module_positions_ee": {"type": "array"},
            },
            "required": ["module_positions_ee"],
        },
    ),
    "/skin/raw": (
        "vtac.SkinRawChunk",
        {
            "type": "object",
            "description": "Bytes (serial) or frames (CAN) exactly as read from the skin's transport.",
            "properties": {
                "host_time_ns": {"type": "integer", "description": "time.monotonic_ns() when read"},
                "transport": {"type": "string", "enum": ["serial", "can"]},
                "data": {"type": "string", "contentEncoding": "base64"},
            },
            "required": ["host_time_ns", "transport", "data"],
        },
    ),
    "/skin/acquisition": (
        "vtac.SkinAcquisition",
        {
            "type": "object",
            "description": "Which decoded frames the controller averaged (tare: off contact above the vertex; contact).",
            "properties": {
                "vertex": {"type": "integer"},
                "purpose": {"type": "string", "enum": ["tare", "contact"]},
                "sequences": {"type": "array", "items": {"type": "integer"}},
                "device_time_us": {"type": "array", "items": {"type": "integer"}},
                "host_time_ns": {"type": "array", "items": {"type": "integer"}},
            },
            "required": ["vertex", "purpose", "sequences", "device_time_us"],
        },
    ),
    "/arm/command": (
        "vtac.ArmCommand",
        {
            "type": "object",
            "description": "A call made to the arm, before it was sent: move_to, press, set_impedance, stop, recover, state.",
            "properties": {"call": {"type": "string"}, "index": {"type": "integer"}, "args": {"type": "object"}},
            "required": ["call", "index", "args"],
        },
    ),
    "/arm/result": (
        "vtac.ArmResult",
        {
            "type": "object",
            "description": "What the call returned (measured state, press result) or the error it raised.",
            "properties": {
                "call": {"type": "string"},
                "index": {"type": "integer"},
                "state": {"oneOf": [_ARM_STATE, {"type": "null"}]},
                "press": {"type": ["object", "null"]},
                "error": {"type": ["object", "null"]},
            },
            "required": ["call", "index"],
        },
    ),
    "/arm/state": ("vtac.ArmState", _ARM_STATE),
    "/exploration/contacts": (
        "vtac.Contacts",
        {
            "type": "object",
            "description": "Contacts of one press: modules >= beta, base-frame points (m), mean skin-frame forces (N).",
            "properties": {
                "vertex": {"type": "integer"},
                "modules": {"type": "array", "items": {"type": "integer"}},
                "points": {"type": "array"},
                "forces": {"type": "array"},
                "T_base_ee": _MATRIX4,
                "press": {"type": "object"},
            },
            "required": ["vertex", "modules", "points", "forces", "T_base_ee"],
        },
    ),
    "/exploration/vertex_done": (
        "vtac.VertexDone",
        {
            "type": "object",
            "description": "Vertex completed: its contacts are final and the arm is back at approach height.",
            "properties": {
                "vertex": {"type": "integer"},
                "contacts": {"type": "integer"},
                "crc32": {
                    "type": "string",
                    "pattern": "^[0-9a-f]{8}$",
                    "description": "CRC-32 (zlib, 8 hex digits) of the file's bytes from the end of the previous marker "
                    "(or the start of the file) to the start of this marker's data (its own record header included)",
                },
            },
            "required": ["vertex", "contacts", "crc32"],
        },
    ),
    # -- anytime recognition (vtac explore --model): the posterior after every press -----------------
    "/exploration/recognition": (
        "vtac.Posterior",
        {
            "type": "object",
            "description": "Recognition from the contacts so far, after the press at vertex (before its completed marker).",
            "properties": {
                "vertex": {"type": "integer"},
                "presses": {"type": "integer"},
                "planned": {"type": "integer"},
                "label": {"type": ["string", "null"], "description": "top class (null: nothing to describe yet)"},
                "confidence": {"type": ["number", "null"], "description": "its calibrated probability"},
                "unknown": {"type": ["number", "null"], "description": "P(unknown object)"},
                "rejected": {"type": "boolean"},
                "decided": {"type": "boolean", "description": "the stop rule holds: the session ends after this press"},
                "update_ms": {"type": "number"},
                "probabilities": {"type": "object"},
            },
            "required": ["vertex", "presses", "label", "decided"],
        },
    ),
    # -------------------------------------------------------------------------------------------------
    "/exploration/event": (
        "vtac.SessionEvent",
        {
            "type": "object",
            "description": "start, warning (e.g. a tare rejected for load), abort (reason, vertex, message), end of a segment.",
            "properties": {
                "kind": {"type": "string", "enum": ["start", "warning", "abort", "end"]},
                "vertex": {"type": ["integer", "null"]},
                "reason": {"type": ["string", "null"]},
                "message": {"type": ["string", "null"]},
            },
            "required": ["kind"],
        },
    ),
}
