"""SHA-256 digests: of bytes, of a file, of a JSON-able object (the one place
sandcal hashes what it reads or keys)."""

from __future__ import annotations

import hashlib
import json
import os


def sha256_bytes(data: bytes) -> str:
    """Hex sha256 digest of *data*."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes, read in chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def sha256_json(obj) -> str:
    """Hex sha256 of the canonical JSON of *obj* (sorted keys, ``str`` for the rest)."""
    return sha256_bytes(json.dumps(obj, sort_keys=True, default=str).encode())
