"""File hashes: one helper for every place that pins a file by its sha256 (bundle files,
policy models). Imports nothing of the SDK, so both the bundle reader and the policies can
use it without importing each other."""

from __future__ import annotations

import hashlib
from pathlib import Path


def sha256_file(path: str | Path) -> str:
    """The hex sha256 of the file at ``path``, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
