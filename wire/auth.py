"""Optional message authentication: HMAC-SHA256 of key and payload with a per-run key.

The tag travels as the sample's Zenoh attachment, so payload bytes (and recordings) are the
same with or without authentication. A receiver with a key rejects unsigned and forged
messages; replays of a genuine message are already rejected by their sequence number.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets


def new_key() -> str:
    """A fresh per-run key (hex)."""
    return secrets.token_hex(32)


def tag(key_hex: str, key_expr: str, payload: bytes) -> bytes:
    return hmac.new(bytes.fromhex(key_hex), key_expr.encode() + b"\0" + payload,
                    hashlib.sha256).digest()


def check(key_hex: str, key_expr: str, payload: bytes, attachment: bytes | None) -> str | None:
    """None if authentic, else the reason to reject it."""
    if not attachment:
        return "unsigned"
    if not hmac.compare_digest(attachment, tag(key_hex, key_expr, payload)):
        return "forged signature"
    return None
