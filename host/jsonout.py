"""Strict JSON: every ``--json`` print and every JSON file the host stack writes goes through :func:`dumps`.

What is written, and how:

- ``dict`` (keys ``str``, ``int``, finite ``float``, ``bool``, ``None`` or numpy scalars of those:
  written as strings, the way :mod:`json` does), ``list`` and ``tuple`` (a JSON array), ``str``,
  ``int``, ``float``, ``bool``, ``None``;
- numpy scalars as the Python number or bool they hold, numpy arrays as nested arrays
  (``ndarray.tolist()``; an object array element by element);
- :class:`pathlib.PurePath` as its string;
- a float that is NaN or infinite (Python or numpy) as ``null``: JSON has no NaN or infinity, and
  ``json.dumps``' default ``NaN`` token is not JSON (strict parsers such as ``jq`` or a browser
  refuse the file). A reader sees ``null`` where no finite number was measured.

Any other value (an object, a set, bytes, a complex number, a datetime, ...) raises
:class:`JSONValueError` (a :class:`TypeError`) naming where it sits, e.g. ``metrics.files.log:
cannot write <class 'X'> as JSON`` (list items as ``rows[1].x``): a value the writer cannot
represent is a bug to hear about, never turned into ``null`` or a string without a word (the
CLI reports it as a one-line error and exits 1). Nothing is written before the whole value has
been checked, so a file written with ``atomic_write_text(path, dumps(obj))`` is whole or absent.

numpy is not imported here: where it is not loaded yet, no value can be a numpy one (and
``softloop`` sets its BLAS threads before numpy loads).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import PurePath

from host.errors import SoftLoopError

__all__ = ["JSONValueError", "dumps", "to_jsonable"]

_REFUSED_KW = ("default", "cls", "allow_nan")


class JSONValueError(SoftLoopError, TypeError):
    """A value :func:`dumps` cannot write; its message names the key path. A :class:`TypeError`
    (what :func:`json.dumps` raises) and a :class:`~host.errors.SoftLoopError`, so the CLI reports
    it as a one-line error and exits 1."""


def _where(path: str) -> str:
    return path or "(top level)"


def _float(x: float):
    x = float(x)
    return x if math.isfinite(x) else None


def _numpy():
    """numpy where it is loaded, else None: with no numpy loaded no value can be a numpy one, and
    importing it here would load it before ``softloop`` sets its BLAS threads (host.cli)."""
    return sys.modules.get("numpy")


def _key(k, path: str):
    np = _numpy()
    if np is not None and isinstance(k, np.generic):
        k = k.item()
    if isinstance(k, str):
        return str(k)
    if k is None or isinstance(k, bool):  # as json.dumps writes them: "null", "true", "false"
        return json.dumps(k)
    if isinstance(k, int):
        return str(int(k))
    if isinstance(k, float) and math.isfinite(k):
        return repr(float(k))
    raise JSONValueError(f"{_where(path)}: cannot write key {k!r} ({type(k)}) as JSON")


def _join(path: str, key) -> str:
    return f"{path}.{key}" if path else str(key)


def to_jsonable(obj, path: str = ""):
    """``obj`` as plain Python values :func:`json.dumps` writes strictly (NaN/inf -> ``None``);
    raises :class:`JSONValueError` naming the key path of the first value it cannot write."""
    if obj is None or isinstance(obj, bool):
        return obj
    if isinstance(obj, str):
        return str(obj)
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return _float(obj)
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            out[_key(k, path)] = to_jsonable(v, _join(path, k))
        return out
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v, f"{path}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, PurePath):
        return str(obj)
    np = _numpy()
    if np is None:
        raise JSONValueError(f"{_where(path)}: cannot write {type(obj)} as JSON")
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "biuf":
            return to_jsonable(obj.tolist(), path)
        if obj.dtype.kind in "OU":  # objects element by element (each checked), strings as strings
            return to_jsonable(obj.tolist(), path)
        raise JSONValueError(f"{_where(path)}: cannot write a numpy array of dtype {obj.dtype} as JSON")
    if isinstance(obj, np.generic):
        if isinstance(obj, np.bool_):
            return bool(obj)
        if isinstance(obj, np.integer):
            return int(obj)
        if isinstance(obj, np.floating):
            return _float(obj)
    raise JSONValueError(f"{_where(path)}: cannot write {type(obj)} as JSON")


def dumps(obj, **kw) -> str:
    """Strict JSON text of ``obj`` (see the module's docstring for what is written and how);
    keyword arguments go to :func:`json.dumps` (``indent``, ``sort_keys``, ...), except
    ``default``, ``cls`` and ``allow_nan``, which would undo the strictness and are refused."""
    bad = [k for k in _REFUSED_KW if k in kw]
    if bad:
        raise TypeError(f"host.jsonout.dumps does not take {', '.join(bad)}: it writes strict JSON")
    return json.dumps(to_jsonable(obj), allow_nan=False, **kw)
