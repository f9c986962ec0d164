"""Provenance stamps for granflow outputs: the installed version and stable configuration hashes."""

from __future__ import annotations

import hashlib
import json

__all__ = ["granflow_version", "config_hash"]


def granflow_version() -> str:
    try:
        from importlib.metadata import version

        return version("granflow")
    except Exception:  # running from a source tree that was never installed
        return "0+unknown"


def config_hash(config: dict) -> str:
    """Stable short hash of a JSON-able configuration (provenance and caching keys)."""
    blob = json.dumps(config, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]

