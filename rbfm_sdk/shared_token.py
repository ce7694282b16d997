"""The shared token of the SDK's local channels: one alphabet for the command channel
(``RBFM_COMMAND_TOKEN``) and the pose stream (``token_env``), checked in one place.

A token is 1 to 128 characters of ``[A-Za-z0-9._~+/=-]`` (what ``secrets.token_urlsafe``
and base64 give). It is compared in constant time (:func:`same_token`). The pose stream's
handshake writes "no token" as an empty field: :func:`is_token` with ``allow_empty``.
"""

from __future__ import annotations

import hmac
import re

TOKEN_ALPHABET = "[A-Za-z0-9._~+/=-]"
TOKEN_MAX_LEN = 128
#: how error messages spell the rule
TOKEN_RULE = f"{TOKEN_ALPHABET}{{1,{TOKEN_MAX_LEN}}}"
TOKEN_RE = re.compile(f"{TOKEN_ALPHABET}{{1,{TOKEN_MAX_LEN}}}")


def is_token(value: object, *, allow_empty: bool = False) -> bool:
    """Whether ``value`` is a token (with ``allow_empty``: or ``""``, "none")."""
    if not isinstance(value, str):
        return False
    return (allow_empty and value == "") or TOKEN_RE.fullmatch(value) is not None


def same_token(given: object, expected: str) -> bool:
    """Constant-time comparison of a received value with the expected token (a non-string
    is never the token)."""
    return isinstance(given, str) and hmac.compare_digest(
        given.encode("utf-8", "replace"), expected.encode())
