"""What every PNG of the host stack carries: a stamp saying what was run, and error panels.

:func:`stamp` writes one line of small grey text along the bottom of a figure::

    planar_arm · deepc (firmware) · model 0x1234abcd · 2026-12-20

(the robot, the controller or experiment/method, the model's content hash, or "no model" where
none is involved, and the date, today's in UTC by default), and makes room for it: the figure
grows by :data:`STAMP_IN` inches at the bottom and the axes keep their size in inches. Call it
last, just before :func:`host.fileio.save_figure`: a ``tight_layout()`` after it would lay the
axes out over the stamp again. Stamping a figure twice replaces the line.

:func:`error_panel` draws a tracking error against time on an axis, its mean and maximum in the
legend, so that two controllers whose curves lie on top of each other are told apart at a glance.
"""

from __future__ import annotations

import datetime as _dt

from host.errors import SoftLoopError

__all__ = ["STAMP_GID", "STAMP_IN", "error_panel", "format_hash", "stamp", "stamp_line", "stamp_text"]

STAMP_GID = "softloop-stamp"  #: the gid of the stamp's Text artist (how :func:`stamp_text` finds it)
STAMP_IN = 0.22               #: inches added at the figure's bottom for the stamp
_FONT = 7


def format_hash(model_hash) -> str:
    """``0x`` and the hash in lower-case hexadecimal (at least 8 digits; a string's own length and
    leading zeros kept); ``None`` is "no model". An int or a hexadecimal string (with or without
    ``0x``) is accepted; anything else is refused (:class:`SoftLoopError`)."""
    if model_hash is None:
        return "no model"
    if isinstance(model_hash, bool):
        raise SoftLoopError(f"model hash {model_hash!r} is not a hash (an int or a hexadecimal string)")
    if isinstance(model_hash, int):
        if model_hash < 0:
            raise SoftLoopError(f"model hash {model_hash} is negative")
        return f"model 0x{model_hash:08x}"
    if isinstance(model_hash, str):
        s = model_hash.strip().lower()
        s = s[2:] if s.startswith("0x") else s
        if s and all(c in "0123456789abcdef" for c in s):
            return f"model 0x{s.rjust(8, '0')}"
    raise SoftLoopError(f"model hash {model_hash!r} is not hexadecimal (an int or a hex string, or None)")


def _date(when) -> str:
    if when is None:
        return _dt.datetime.now(_dt.timezone.utc).date().isoformat()
    if isinstance(when, _dt.datetime):
        return when.isoformat(timespec="seconds")
    if isinstance(when, _dt.date):
        return when.isoformat()
    if isinstance(when, str) and when.strip():
        return when.strip()
    raise SoftLoopError(f"stamp date {when!r} is not a date (an ISO string, a date or None for today)")


def stamp_line(*, robot, controller, model_hash, when=None) -> str:
    """The stamp's text: ``robot · controller · model 0x… · YYYY-MM-DD`` (see :func:`stamp`)."""
    parts = [str(robot) if robot not in (None, "") else "unknown robot",
             str(controller) if controller not in (None, "") else "unknown controller",
             format_hash(model_hash), _date(when)]
    return " · ".join(" ".join(p.split()) for p in parts)  # one line: no newlines inside a part


def stamp(fig, *, robot: str, controller: str, model_hash: str | int | None, when: str | None = None):
    """Write the one-line stamp (:func:`stamp_line`) in small text at the bottom of ``fig`` and
    return its Text artist (gid :data:`STAMP_GID`). The first stamp grows the figure by
    :data:`STAMP_IN` inches at the bottom (a constrained or tight layout gets the strip as a margin;
    fixed axes are moved up); a second one replaces the text. Call it after the figure's layout
    (``tight_layout``) and before saving. A robot or controller of None reads "unknown robot" /
    "unknown controller"; a bad hash or date is refused (:class:`SoftLoopError`)."""
    line = stamp_line(robot=robot, controller=controller, model_hash=model_hash, when=when)
    old = [t for t in fig.texts if t.get_gid() == STAMP_GID]
    if old:
        for t in old:
            t.remove()
    else:
        _make_room(fig, STAMP_IN)
    h = fig.get_figheight()
    return fig.text(0.006, 0.35 * STAMP_IN / h, line, ha="left", va="bottom", fontsize=_FONT, color="0.35",
                    gid=STAMP_GID)


def _make_room(fig, dh: float) -> None:
    """Grow ``fig`` by ``dh`` inches at the bottom, keeping everything drawn above the strip."""
    from matplotlib.layout_engine import ConstrainedLayoutEngine, TightLayoutEngine

    h0 = fig.get_figheight()
    h1 = h0 + dh
    engine = fig.get_layout_engine()
    fig.set_figheight(h1)
    frac = dh / h1
    if isinstance(engine, ConstrainedLayoutEngine):
        engine.set(rect=(0.0, frac, 1.0, 1.0 - frac))
        return
    if isinstance(engine, TightLayoutEngine):
        engine.set(rect=(0.0, frac, 1.0, 1.0))  # tight_layout's rect: (left, bottom, right, top)
        return

    def up(y):
        return (y * h0 + dh) / h1

    for ax in fig.axes:
        p = ax.get_position(original=True)
        ax.set_position([p.x0, up(p.y0), p.width, p.height * h0 / h1])
    for t in fig.texts:  # suptitle and other figure-coordinate text
        if t.get_transform() == fig.transFigure:
            x, y = t.get_position()
            t.set_y(up(y))


def stamp_text(fig) -> str | None:
    """The stamp line on ``fig`` (None when it has none)."""
    for t in fig.texts:
        if t.get_gid() == STAMP_GID:
            return t.get_text()
    return None


def error_panel(ax, t, err, label: str, unit: str = "mm", **plot_kw):
    """Draw ``err`` against ``t`` on ``ax`` (one line, labelled ``label: mean … unit, max … unit``
    over its finite samples; ``unit=""`` for a unitless error), the y axis "tracking error (unit)"
    from 0 to the largest error of its lines when no error is negative,
    a legend of every labelled line on ``ax``. Returns the Line2D. ``plot_kw`` go to ``ax.plot``
    (colour, style)."""
    import numpy as np

    tt = np.asarray(t, dtype=float).ravel()
    ee = np.asarray(err, dtype=float).ravel()
    if tt.shape != ee.shape:
        raise SoftLoopError(f"error panel {label!r}: {tt.size} times for {ee.size} errors")
    fin = ee[np.isfinite(ee)]
    u = f" {unit}" if unit else ""
    if fin.size:
        lab = f"{label}: mean {fin.mean():.3g}{u}, max {fin.max():.3g}{u}"
    else:
        lab = f"{label}: no samples"
    plot_kw.setdefault("lw", 1)
    (line,) = ax.plot(tt, ee, label=lab, **plot_kw)
    ax.set_ylabel(f"tracking error ({unit})" if unit else "tracking error")
    ys = [np.asarray(ln.get_ydata(), dtype=float) for ln in ax.get_lines()]
    ys = np.concatenate([y[np.isfinite(y)] for y in ys]) if ys else np.empty(0)
    if ys.size and ys.min() >= 0:  # from 0, up to the largest error of every line on the axis
        ax.set_ylim(0.0, 1.05 * ys.max() if ys.max() > 0 else 1.0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    return line
