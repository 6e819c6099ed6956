"""References for the predictive runs: the DeePC paper's sinusoid, scaled to a robot's workspace.

The paper (seeds/004, section IV) tracks Z = 25 sin(0.02 pi t) + 280 mm with X "from the
measured Z-X coupling", in a workspace p_z in [240, 330] mm. A one-input arm reaches only a
curve of tip positions, so the reference must lie on it: here the coupling x = f(z) and the
static input map u = g(z) are fitted (least squares, cubic) to the training data, and the
sinusoid keeps the paper's proportions within the data's range of z (its 5th to 95th
percentile): centre at (280 - 240) / 90 of the range, amplitude 25 / 90 of it, period 100 s.

:func:`workspace_from_data` makes the description (stored in a model artifact's meta by
``softloop train``); :class:`SineReference` evaluates y_ref(t) and the open-loop feed-forward
u_ff(t) = g(z_ref(t)) the pressure-only baseline runs on.
"""

from __future__ import annotations

import math

import numpy as np

from host.learn.errors import DataError

#: the paper's sinusoid and workspace, mm / s
PAPER_Z_CENTER_MM, PAPER_Z_AMP_MM, PAPER_PERIOD_S = 280.0, 25.0, 100.0
PAPER_Z_RANGE_MM = (240.0, 330.0)
POLY_DEGREE = 3


def _pick(names, want: str, default: int) -> int:
    return names.index(want) if names and want in names else default


def workspace_from_data(us, ys, output_names=None) -> dict:
    """The Z-X coupling and the static input map of a one-input arm from (u, y) trials.

    us, ys : lists of (T, m) and (T, p) arrays (p >= 2: x and z outputs, named tip_x / tip_z when
    the names are given, else outputs 0 and 1). Returns a JSON-able dict.
    """
    u = np.vstack([np.asarray(a, dtype=float).reshape(len(a), -1) for a in us])
    y = np.vstack([np.asarray(a, dtype=float).reshape(len(a), -1) for a in ys])
    if u.shape[0] != y.shape[0] or u.shape[0] < 4 * (POLY_DEGREE + 1):
        raise DataError(f"too few samples ({u.shape[0]}) to fit the workspace of the reference")
    if y.shape[1] < 2:
        raise DataError("the sine reference needs two outputs (tip x and z)")
    names = list(output_names or [])
    xi, zi = _pick(names, "tip_x", 0), _pick(names, "tip_z", 1)
    x, z = y[:, xi], y[:, zi]
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(z)) and np.all(np.isfinite(u))):
        raise DataError("the data for the reference's workspace has non-finite values")
    lo, hi = np.percentile(z, [5.0, 95.0])
    if not hi > lo:
        raise DataError("the training data does not move the tip in z: no workspace for the sine reference")
    zs = (z - lo) / (hi - lo)  # fit on a unit interval (conditioning)
    cx = np.polyfit(zs, x, POLY_DEGREE)
    cu = [np.polyfit(zs, u[:, j], POLY_DEGREE).tolist() for j in range(u.shape[1])]
    return {"x_index": xi, "z_index": zi, "z_lo": float(lo), "z_hi": float(hi), "poly_x_of_z": cx.tolist(),
            "poly_u_of_z": cu, "u_min": u.min(axis=0).tolist(), "u_max": u.max(axis=0).tolist(),
            "p": int(y.shape[1]), "m": int(u.shape[1]),
            "note": "x = f(z) and u = g(z), cubic least squares in s = (z - z_lo) / (z_hi - z_lo)"}


class SineReference:
    """y_ref(t) on the arm's measured Z-X curve, the paper's sinusoid in proportion.

    Hanging down, the tip's z is negative and the paper's p_z is -z: "centre" and "amplitude"
    are taken in p_z, so a larger p_z is a longer reach down, as in the paper.
    """

    def __init__(self, ws: dict, period_s: float = PAPER_PERIOD_S):
        if not period_s > 0:
            raise DataError(f"the reference period must be > 0 s, got {period_s}")
        self.ws = ws
        self.period_s = float(period_s)
        lo, hi = ws["z_lo"], ws["z_hi"]
        (plo, phi) = PAPER_Z_RANGE_MM
        frac_c = (PAPER_Z_CENTER_MM - plo) / (phi - plo)
        frac_a = PAPER_Z_AMP_MM / (phi - plo)
        # p_z = -z when the arm hangs (z < 0): the paper's centre fraction counts from the top
        self.down = (lo + hi) < 0
        if self.down:
            pz_lo, pz_hi = -hi, -lo
        else:
            pz_lo, pz_hi = lo, hi
        self.pz_center = pz_lo + frac_c * (pz_hi - pz_lo)
        self.pz_amp = frac_a * (pz_hi - pz_lo)
        self._cx = np.asarray(ws["poly_x_of_z"], dtype=float)
        self._cu = [np.asarray(c, dtype=float) for c in ws["poly_u_of_z"]]
        self._u_lo = np.asarray(ws["u_min"], dtype=float)
        self._u_hi = np.asarray(ws["u_max"], dtype=float)

    def z(self, t: float) -> float:
        pz = self.pz_center + self.pz_amp * math.sin(2.0 * math.pi * t / self.period_s)
        return -pz if self.down else pz

    def _s(self, z: float) -> float:
        return (z - self.ws["z_lo"]) / (self.ws["z_hi"] - self.ws["z_lo"])

    def __call__(self, t: float) -> list:
        """y_ref(t): the model's output vector (x and z at their indices, other outputs 0)."""
        z = self.z(t)
        y = [0.0] * self.ws["p"]
        y[self.ws["z_index"]] = z
        y[self.ws["x_index"]] = float(np.polyval(self._cx, self._s(z)))
        return y

    def feedforward(self, t: float) -> list:
        """u_ff(t) = g(z_ref(t)): the static map's input for the reference (the open-loop baseline)."""
        s = self._s(self.z(t))
        u = [float(np.polyval(c, s)) for c in self._cu]
        return [float(min(max(v, lo), hi)) for v, lo, hi in zip(u, self._u_lo, self._u_hi)]

    def describe(self) -> dict:
        return {"kind": "sine", "period_s": self.period_s, "pz_center_m": self.pz_center, "pz_amplitude_m": self.pz_amp,
                "paper": "Z = 25 sin(0.02 pi t) + 280 mm in p_z [240, 330] mm, scaled to the data's z range",
                "z_range_m": [self.ws["z_lo"], self.ws["z_hi"]]}
