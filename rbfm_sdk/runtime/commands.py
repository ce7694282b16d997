"""Commands for the planner, one import away: the model (:mod:`command_model`), the loop's
view (:mod:`command_state`), the wire format (:mod:`command_wire`), the text service
(:mod:`command_text`), what a line does (:mod:`command_intake`), the server
(:mod:`command_server`) and the client (:mod:`command_client`).

The channel, in short (``docs/streaming.md``, ``docs/hostile_input.md``)::

    {"text": "wave right hand"}   -> {"ok": true, "seq": 3, "tick": 301, "cmd_seq": 4, "t_s": 6.02}
    {"target": [1.0, 0.5, 0.8]}   -> accepted likewise
    {"cmd_vel": [0.5, 0.0, 0.0]}  -> accepted likewise (m/s, m/s, rad/s)
    {"target": null} / {"text": null} -> clears it
    {"stop": true}                -> asks the run to stop
    anything else                 -> {"ok": false, "error": "..."} (counted)
"""

from rbfm_sdk.runtime.command_client import describe_answer, send_command
from rbfm_sdk.runtime.command_intake import MAX_RATE_HZ, CommandIntake
from rbfm_sdk.runtime.command_model import (
    CMD_VEL_MAX,
    MAX_TEXT_LEN,
    TARGET_MAX_M,
    Command,
    command_fields,
    command_from_fields,
    parse_cmd_vel,
    parse_script,
)
from rbfm_sdk.runtime.command_server import (
    IDLE_TIMEOUT_S,
    LINE_TIMEOUT_S,
    MAX_CONNECTIONS,
    RESERVED_LINE_TIMEOUT_S,
    CommandServer,
    CommandStats,
)
from rbfm_sdk.runtime.command_state import CommandState
from rbfm_sdk.runtime.command_text import TextRefused, TextService
from rbfm_sdk.runtime.command_wire import (
    DEFAULT_PORT,
    FIELDS,
    MAX_DEPTH,
    MAX_INT_DIGITS,
    MAX_LINE_BYTES,
    TOKEN_ENV,
    command_token,
    decode_line,
    validate_message,
)

__all__ = [
    "CMD_VEL_MAX", "DEFAULT_PORT", "FIELDS", "IDLE_TIMEOUT_S", "LINE_TIMEOUT_S",
    "MAX_CONNECTIONS", "MAX_DEPTH", "MAX_INT_DIGITS", "MAX_LINE_BYTES", "MAX_RATE_HZ",
    "MAX_TEXT_LEN", "RESERVED_LINE_TIMEOUT_S", "TARGET_MAX_M", "TOKEN_ENV", "Command",
    "CommandIntake", "CommandServer", "CommandState", "CommandStats", "TextRefused",
    "TextService", "command_fields", "command_from_fields", "command_token", "decode_line",
    "describe_answer", "parse_cmd_vel", "parse_script", "send_command", "validate_message",
]
