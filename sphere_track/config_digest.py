"""Which run a config makes: the digest ``metrics.json`` records (``config_sha256``), and the keys
that only show a run, which neither the digest nor a report's comparison of runs counts.

``--resume`` keeps a finished run only when its digest is the job's (cli/task.py); a report's table
cell warns when its runs' settings differ in anything but these keys and the seed
(report/cell_settings.py)."""

from __future__ import annotations

import hashlib
import json

DIGEST_KEY = "config_sha256"
SHOWS_ONLY = frozenset({"progress", "live", "live_port"})  # how a run is watched, not what it computes


def config_digest(plain: dict) -> str:
    """The SHA-256 of a run's config as it runs (``compose.to_plain``: resolved, without Hydra's
    node), less ``SHOWS_ONLY``."""
    kept = {k: v for k, v in plain.items() if k not in SHOWS_ONLY}
    text = json.dumps(kept, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()
