"""The pose-stream line protocol ``rbfm-pose/1``: a strict parser and its encoder.

One ASCII line per tracker per capture (100 Hz per tracker, paper appendix "Global
Localization"), ``\\n``-terminated (a ``\\r`` before it is tolerated, for Windows senders),
at most :data:`MAX_LINE_BYTES` bytes, comma-separated, no spaces::

    P,<t_ns>,<seq>,<tracker>,<valid>,<px>,<py>,<pz>,<qw>,<qx>,<qy>,<qz>[,<vx>,<vy>,<vz>,<wx>,<wy>,<wz>]

====================  ========================================================================
field                 meaning
====================  ========================================================================
``P``                 record tag (pose)
``t_ns``              capture time, integer nanoseconds, ``0 … 2**63-1``, in the *sender's*
                      clock (see ``clock_sync`` in the localisation config)
``seq``               per-tracker sequence number, integer ``0 … 2**64-1``; gaps = drops
``tracker``           tracker id, ``[A-Za-z0-9_-]{1,32}`` (e.g. ``pelvis``, ``hand``)
``valid``             ``1`` tracking OK, ``0`` lost (pose fields present but meaningless)
``px py pz``          tracker position, metres, in the tracker world frame: right-handed,
                      **z up** (a y-up system such as OpenVR/Motive is converted by the sender)
``qw qx qy qz``       tracker orientation, unit quaternion **w, x, y, z** (norm within
                      :data:`QUAT_NORM_TOL` of 1 when ``valid`` is 1; consumers normalise)
``vx … wz``           optional linear (m/s) and angular (rad/s) velocity, world frame
====================  ========================================================================

Numbers are plain decimals (``-1.25``, ``3e-05``); ``nan``, ``inf``, ``_`` separators, signs
on integers and surrounding whitespace are rejected. The encoder writes ``repr(float)``, so
``parse_line(encode_sample(s)) == s`` exactly.

Handshake (client speaks first, one line each way)::

    client → server   HELLO,1,<token>        token [A-Za-z0-9._~+/=-]{0,128}, empty = none
    server → client   WELCOME,1              then the P lines follow
                      DENIED,<reason>        and the server closes the connection

A server bound to loopback with no token configured accepts any token; otherwise the token
must match (compared in constant time). Every parse failure raises :class:`ProtocolError`,
whose ``field`` names the offending field.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from rbfm_sdk.errors import RbfmError
from rbfm_sdk.shared_token import TOKEN_RULE, is_token

PROTOCOL_VERSION = 1
MAX_LINE_BYTES = 512
QUAT_NORM_TOL = 1e-3
POSE_TAG = "P"
N_FIELDS_BASE = 12
N_FIELDS_WITH_VEL = 18

FIELDS = (
    "tag", "t_ns", "seq", "tracker", "valid", "px", "py", "pz", "qw", "qx", "qy", "qz",
    "vx", "vy", "vz", "wx", "wy", "wz",
)

_INT_RE = re.compile(r"[0-9]{1,20}")
_FLOAT_RE = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]{1,4})?")
_TRACKER_RE = re.compile(r"[A-Za-z0-9_-]{1,32}")
_REASON_RE = re.compile(r"[ -~]{0,200}")  # printable ASCII


class ProtocolError(RbfmError, ValueError):
    """A line does not follow ``rbfm-pose/1``; ``field`` names where it failed."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"pose line field {field!r}: {message}")
        self.field = field


@dataclass(frozen=True, kw_only=True)
class PoseSample:
    """One tracker pose as sent: tracker world frame (z up), metres, quaternion wxyz."""

    t_ns: int
    seq: int
    tracker: str
    valid: bool
    pos_m: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    lin_vel_m_s: tuple[float, float, float] | None = None
    ang_vel_rad_s: tuple[float, float, float] | None = None

    @property
    def t_s(self) -> float:
        return self.t_ns * 1e-9


@dataclass(frozen=True, kw_only=True)
class Hello:
    version: int
    token: str


# --------------------------------------------------------------------------- parsing


def _text(line: bytes | str) -> str:
    if isinstance(line, str):
        if not line.isascii():
            raise ProtocolError("line", "not ASCII")
        line = line.encode("ascii")
    raw = bytes(line)
    if len(raw) > MAX_LINE_BYTES + 2:
        raise ProtocolError("line", f"{len(raw)} bytes, at most {MAX_LINE_BYTES}")
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError("line", "not ASCII") from None
    if text.endswith("\n"):
        text = text[:-1]
    if text.endswith("\r"):
        text = text[:-1]
    if len(text) > MAX_LINE_BYTES:
        raise ProtocolError("line", f"{len(text)} bytes, at most {MAX_LINE_BYTES}")
    if "\n" in text or "\r" in text:
        raise ProtocolError("line", "embedded line break")
    return text


def _int(field: str, text: str, max_value: int) -> int:
    if not _INT_RE.fullmatch(text):
        raise ProtocolError(field, f"{text[:40]!r} is not a non-negative decimal integer")
    value = int(text)
    if value > max_value:
        raise ProtocolError(field, f"{value} above the maximum {max_value}")
    return value


def _float(field: str, text: str) -> float:
    if not _FLOAT_RE.fullmatch(text):
        raise ProtocolError(field, f"{text[:40]!r} is not a decimal number")
    value = float(text)
    if not math.isfinite(value):
        raise ProtocolError(field, f"{text[:40]!r} is not finite")
    return value


def _floats(names: tuple[str, ...], parts: list[str]) -> tuple[float, ...]:
    return tuple(_float(n, p) for n, p in zip(names, parts, strict=True))


def parse_line(line: bytes | str) -> PoseSample:
    """Parse one ``P`` line (with or without its newline) into a :class:`PoseSample`."""
    parts = _text(line).split(",")
    if parts[0] != POSE_TAG:
        raise ProtocolError("tag", f"{parts[0][:40]!r}, expected {POSE_TAG!r}")
    if len(parts) not in (N_FIELDS_BASE, N_FIELDS_WITH_VEL):
        raise ProtocolError(
            "line", f"{len(parts)} fields, expected {N_FIELDS_BASE} or {N_FIELDS_WITH_VEL}"
        )
    t_ns = _int("t_ns", parts[1], 2**63 - 1)
    seq = _int("seq", parts[2], 2**64 - 1)
    if not _TRACKER_RE.fullmatch(parts[3]):
        raise ProtocolError("tracker", f"{parts[3][:40]!r} does not match [A-Za-z0-9_-]{{1,32}}")
    if parts[4] not in ("0", "1"):
        raise ProtocolError("valid", f"{parts[4][:40]!r}, expected 0 or 1")
    valid = parts[4] == "1"
    pos = _floats(FIELDS[5:8], parts[5:8])
    quat = _floats(FIELDS[8:12], parts[8:12])
    if valid:
        norm = math.sqrt(sum(v * v for v in quat))
        if abs(norm - 1.0) > QUAT_NORM_TOL:
            raise ProtocolError("qw", f"quaternion norm {norm:.6g}, expected 1 ± {QUAT_NORM_TOL}")
    lin = ang = None
    if len(parts) == N_FIELDS_WITH_VEL:
        lin = _floats(FIELDS[12:15], parts[12:15])
        ang = _floats(FIELDS[15:18], parts[15:18])
    return PoseSample(
        t_ns=t_ns, seq=seq, tracker=parts[3], valid=valid,
        pos_m=pos, quat_wxyz=quat, lin_vel_m_s=lin, ang_vel_rad_s=ang,  # type: ignore[arg-type]
    )


def encode_sample(s: PoseSample) -> bytes:
    """The ``P`` line of ``s`` with its ``\\n``; raises :class:`ProtocolError` on bad values."""
    if not _TRACKER_RE.fullmatch(s.tracker):
        raise ProtocolError("tracker", f"{s.tracker!r} does not match [A-Za-z0-9_-]{{1,32}}")
    if not (0 <= s.t_ns < 2**63) or not (0 <= s.seq < 2**64):
        raise ProtocolError("t_ns" if not 0 <= s.t_ns < 2**63 else "seq", "out of range")
    if len(s.pos_m) != 3 or len(s.quat_wxyz) != 4:
        raise ProtocolError("px" if len(s.pos_m) != 3 else "qw", "expected 3 + 4 numbers")
    values = [*s.pos_m, *s.quat_wxyz]
    if (s.lin_vel_m_s is None) != (s.ang_vel_rad_s is None):
        raise ProtocolError("vx", "linear and angular velocity go together")
    if s.lin_vel_m_s is not None and s.ang_vel_rad_s is not None:
        values += [*s.lin_vel_m_s, *s.ang_vel_rad_s]
    floats = []
    for name, v in zip(FIELDS[5:], values, strict=False):
        f = float(v)
        if not math.isfinite(f):
            raise ProtocolError(name, f"{f} is not finite")
        floats.append(repr(f))
    norm = math.sqrt(sum(float(v) ** 2 for v in s.quat_wxyz))
    if s.valid and abs(norm - 1.0) > QUAT_NORM_TOL:
        raise ProtocolError("qw", f"quaternion norm {norm:.6g}, expected 1 ± {QUAT_NORM_TOL}")
    head = [POSE_TAG, str(int(s.t_ns)), str(int(s.seq)), s.tracker, "1" if s.valid else "0"]
    return (",".join(head + floats) + "\n").encode("ascii")


# --------------------------------------------------------------------------- handshake


def encode_hello(token: str | None) -> bytes:
    token = token or ""
    if not is_token(token, allow_empty=True):
        raise ProtocolError("token", f"must match {TOKEN_RULE}, or be empty (none)")
    return f"HELLO,{PROTOCOL_VERSION},{token}\n".encode("ascii")


def parse_hello(line: bytes | str) -> Hello:
    parts = _text(line).split(",")
    if parts[0] != "HELLO" or len(parts) != 3:
        raise ProtocolError("tag", "expected HELLO,<version>,<token>")
    version = _int("version", parts[1], 2**16)
    if not is_token(parts[2], allow_empty=True):
        raise ProtocolError("token", f"must match {TOKEN_RULE}, or be empty (none)")
    return Hello(version=version, token=parts[2])


def encode_welcome() -> bytes:
    return f"WELCOME,{PROTOCOL_VERSION}\n".encode("ascii")


def encode_denied(reason: str) -> bytes:
    clean = "".join(c if c.isascii() and c.isprintable() else "?" for c in reason)[:200]
    return f"DENIED,{clean}\n".encode("ascii")


def parse_reply(line: bytes | str) -> tuple[bool, str]:
    """``(accepted, detail)`` from the server's handshake reply."""
    text = _text(line)
    tag, _, rest = text.partition(",")
    if tag == "WELCOME":
        version = _int("version", rest, 2**16)
        if version != PROTOCOL_VERSION:
            raise ProtocolError("version", f"server speaks {version}, we speak {PROTOCOL_VERSION}")
        return True, ""
    if tag == "DENIED" and _REASON_RE.fullmatch(rest):
        return False, rest
    raise ProtocolError("tag", f"{tag[:40]!r}, expected WELCOME or DENIED")
