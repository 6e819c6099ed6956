"""The DBC codec: protocol/softloop.dbc loaded once with cantools.

``protocol/softloop.dbc`` is the single source of truth for every CAN message; nothing in the
host re-declares a message by hand. The repository root is two levels above ``host/protocol``.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cantools

#: Repository root (``host/protocol`` -> ``host`` -> root).
REPO_ROOT = Path(__file__).resolve().parents[2]
#: The DBC every transport and codec uses.
DBC_PATH = REPO_ROOT / "protocol" / "softloop.dbc"


@lru_cache(maxsize=None)
def _load(path: str) -> cantools.database.can.Database:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(
            f"SoftLoop DBC not found at {p}: the host package expects protocol/softloop.dbc "
            "two levels above host/protocol (run from a full checkout of the repository)"
        )
    return cantools.database.load_file(str(p), database_format="dbc", strict=True)


def load_db(path: str | Path | None = None) -> cantools.database.can.Database:
    """Return the SoftLoop DBC, parsed with ``strict=True`` (cached: parsed once per path).

    Parameters
    ----------
    path : str or Path, optional
        DBC file to load; default :data:`DBC_PATH`.

    Returns
    -------
    cantools.database.can.Database
        Shared, cached instance: do not modify it.
    """
    return _load(str(Path(path).resolve() if path is not None else DBC_PATH))


@lru_cache(maxsize=None)
def _lengths(path: str) -> tuple[tuple[int, int], ...]:
    db = _load(path)
    return tuple(sorted((m.frame_id, m.length) for m in db.messages))


def message_lengths(path: str | Path | None = None) -> dict[int, int]:
    """Return ``{frame_id: length in bytes}`` for every message of the DBC (a fresh dict)."""
    return dict(_lengths(str(Path(path).resolve() if path is not None else DBC_PATH)))
