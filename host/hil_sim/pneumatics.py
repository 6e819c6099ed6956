"""Pneumatic chambers: valve orifice flow, compressible chamber gas, pressure -> bending moment.

Valve flow (ISO 6358 form)
--------------------------
Mass flow through a valve of sonic conductance ``C`` (m^3/(s Pa)) and critical pressure ratio
``b``, between absolute pressures ``P1`` and ``P2``; the upstream side is whichever is higher and
``r = P_down / P_up``::

    q = C * rho0 * P_up * sqrt(T0 / T) * phi(r)          (kg/s, from up to down)
    phi(r) = 1                                            r <= b        (choked)
           = sqrt(1 - ((r - b) / (1 - b))**2)             b < r <= r_l  (subsonic)
           = (1 - r) / (1 - r_l) * phi(r_l)               r_l < r <= 1  (laminar)

with ``rho0 = 1.185 kg/m^3`` and ``T0 = 293.15 K`` (the ANR reference atmosphere of ISO 8778) and
``r_l = 0.999``. The linear last piece (as the 2013 edition of ISO 6358 has it) makes the flow
Lipschitz at zero pressure difference, so the chamber ODE is not stiff near equilibrium.

Chamber gas
-----------
Ideal gas, polytropic with index ``n`` (``pneumatics.polytropic_index``; 1.0 = isothermal, the
value shipped: thin latex bladder, slow exchange relative to heat transfer); the gas entering is
at the supply temperature ``T``. The volume grows with gauge pressure, ``V(p) = V0 + c p``.
With ``P`` absolute, ``q_in`` from the supply through the inlet valve and ``q_out`` to the
atmosphere through the exhaust valve::

    dP/dt = n R T (q_in - q_out) / (V(p) + n c P)

A chamber fed only from the supply and the atmosphere stays within ``[P_atm, P_supply]``; the
step enforces it against round-off.

One tick
--------
The firmware reports, per tick of length ``dt``, the seconds each valve is open; the valve is
open for the first ``t_on`` seconds of the tick. :meth:`Chamber.step` splits the tick at the
valve switching instants and integrates each piece with Heun's method (RK2) in sub-steps of at
most ``sim.max_substep_s`` (and at most 0.2 / the fastest linearised rate of the chamber ODE, so a
small chamber with big valves stays accurate); a piece with both valves closed costs nothing (no
leak is modelled).

Pressure sensor (Honeywell SSC analog transfer function, ratiometric ADC)
-------------------------------------------------------------------------
The sensor's output is ``v_min + (v_max - v_min) * p / p_max`` of its supply (10 % .. 90 % for
the SSCDANN100PGAA5, 0 .. 100 psi gauge = 0 .. 689476 Pa), read by an ADC of ``bits`` bits
referenced to the same supply, so with ``N = 2**bits - 1``::

    counts = clip(round((v_min + (v_max - v_min) * (p + noise) / p_max) * N), 0, N)
    p      = (counts / N - v_min) / (v_max - v_min) * p_max          (counts_to_pa)

``noise`` is Gaussian with standard deviation ``sensor.noise_pa``. The firmware converts counts to
Pa with exactly the second formula (``sl_params_counts_to_pa``). One count is
``p_max / ((v_max - v_min) * N)`` Pa (210 Pa at 12 bits, 842 Pa at 10 bits for 0-100 psi).
"""

from __future__ import annotations

import math
import random

from .robot_config import ChamberConfig, PneumaticsConfig, SensorConfig, SimConfig

__all__ = [
    "R_AIR",
    "RHO0_ANR",
    "T0_ANR",
    "LAMINAR_RATIO",
    "orifice_mass_flow",
    "Chamber",
    "PressureSensor",
    "counts_to_pa",
    "pa_to_counts",
    "chamber_moment_nm",
]

R_AIR = 287.05      # J/(kg K), specific gas constant of dry air
RHO0_ANR = 1.185    # kg/m^3, ISO 8778 reference atmosphere (20 C, 100 kPa, 65 % RH)
T0_ANR = 293.15     # K
LAMINAR_RATIO = 0.999


def _phi(r: float, b: float) -> float:
    if r <= b:
        return 1.0
    if r <= LAMINAR_RATIO:
        x = (r - b) / (1.0 - b)
        return math.sqrt(1.0 - x * x)
    x = (LAMINAR_RATIO - b) / (1.0 - b)
    return (1.0 - r) / (1.0 - LAMINAR_RATIO) * math.sqrt(1.0 - x * x)


def orifice_mass_flow(p1_abs: float, p2_abs: float, conductance_m3_per_s_pa: float,
                      critical_ratio: float, temperature_k: float = T0_ANR) -> float:
    """Mass flow (kg/s) through a valve from node 1 to node 2 (negative: from 2 to 1).

    Parameters
    ----------
    p1_abs, p2_abs : float
        Absolute pressures of the two nodes, Pa (> 0).
    conductance_m3_per_s_pa : float
        ISO 6358 sonic conductance C, m^3/(s Pa) (1 dm^3/(s bar) = 1e-8 m^3/(s Pa)).
    critical_ratio : float
        ISO 6358 critical pressure ratio b, in [0, 1).
    temperature_k : float
        Upstream gas temperature, K.
    """
    if p1_abs >= p2_abs:
        up, down, sign = p1_abs, p2_abs, 1.0
    else:
        up, down, sign = p2_abs, p1_abs, -1.0
    k = conductance_m3_per_s_pa * RHO0_ANR * math.sqrt(T0_ANR / temperature_k)
    return sign * k * up * _phi(down / up, critical_ratio)


def chamber_moment_nm(p_gauge_pa: float, chamber: ChamberConfig, pneu: PneumaticsConfig) -> float:
    """Bending moment of one chamber, N m: side * k_bend * p (positive bends toward +x)."""
    return chamber.side * pneu.bending_moment_nm_per_pa * p_gauge_pa


class Chamber:
    """One pneumatic chamber with its inlet (from the supply) and exhaust (to atmosphere) valve.

    Parameters
    ----------
    pneu : PneumaticsConfig
    sim : SimConfig
        ``dt_s`` (the tick) and ``max_substep_s``.
    p0_pa : float
        Initial gauge pressure, in [0, supply].

    Attributes
    ----------
    p : float
        Gauge pressure, Pa.
    """

    def __init__(self, pneu: PneumaticsConfig, sim: SimConfig, p0_pa: float = 0.0):
        if not (0.0 <= p0_pa <= pneu.supply_pa):
            raise ValueError(f"initial chamber pressure must be in [0, supply = "
                             f"{pneu.supply_pa:g}] Pa gauge (got {p0_pa!r})")
        self.dt = sim.dt_s
        self.pa = pneu.atmosphere_pa
        self.ps = pneu.supply_pa + pneu.atmosphere_pa          # absolute supply
        self.v0_minus = pneu.chamber_volume_m3 - pneu.chamber_compliance_m3_per_pa * self.pa
        self.c = pneu.chamber_compliance_m3_per_pa
        self.n = pneu.polytropic_index
        self.nrt = pneu.polytropic_index * R_AIR * pneu.temperature_k
        tf = math.sqrt(T0_ANR / pneu.temperature_k)
        iv, ev = pneu.inlet_valve, pneu.exhaust_valve
        self.k_in = iv.sonic_conductance_m3_per_s_pa * RHO0_ANR * tf
        self.b_in = iv.critical_pressure_ratio
        self.k_ex = ev.sonic_conductance_m3_per_s_pa * RHO0_ANR * tf
        self.b_ex = ev.critical_pressure_ratio
        self.P = p0_pa + self.pa                                # absolute
        # constants of phi
        self._inv_in = 1.0 / (1.0 - self.b_in)
        self._inv_ex = 1.0 / (1.0 - self.b_ex)
        self._lam_in = _phi(LAMINAR_RATIO, self.b_in) / (1.0 - LAMINAR_RATIO)
        self._lam_ex = _phi(LAMINAR_RATIO, self.b_ex) / (1.0 - LAMINAR_RATIO)
        # fastest linearised rate of the chamber ODE: the laminar piece near equilibrium,
        # d(dP/dt)/dP = n R T * k * phi(r_l)/(1 - r_l) / (V + n c P), largest at the smallest V
        g_max = max(self.k_in * self._lam_in, self.k_ex * self._lam_ex)
        v_min = self.v0_minus + self.c * self.pa + self.n * self.c * self.pa
        self.rate_max = self.nrt * g_max / v_min                  # 1/s
        # Heun is stable for h*rate < 2; keep h*rate <= 0.2 for accuracy whatever the config
        self.h_max = min(sim.max_substep_s, 0.2 / self.rate_max)

    @property
    def p(self) -> float:
        return self.P - self.pa

    @p.setter
    def p(self, value: float) -> None:
        if not (0.0 <= value <= self.ps - self.pa):
            raise ValueError(f"chamber pressure must be in [0, supply] Pa gauge (got {value!r})")
        self.P = value + self.pa

    @property
    def volume_m3(self) -> float:
        return self.v0_minus + self.c * self.P

    # -- model

    def mass_flows(self, P: float, inlet_open: bool, exhaust_open: bool) -> tuple[float, float]:
        """(q_in, q_out) in kg/s at absolute chamber pressure P; q_in > 0 fills, q_out > 0 vents."""
        q_in = 0.0
        if inlet_open:
            ps = self.ps
            if ps >= P:
                up, r, s = ps, P / ps, 1.0
            else:
                up, r, s = P, ps / P, -1.0
            b = self.b_in
            if r <= b:
                phi = 1.0
            elif r <= LAMINAR_RATIO:
                x = (r - b) * self._inv_in
                phi = math.sqrt(1.0 - x * x)
            else:
                phi = (1.0 - r) * self._lam_in
            q_in = s * self.k_in * up * phi
        q_out = 0.0
        if exhaust_open:
            pa = self.pa
            if P >= pa:
                up, r, s = P, pa / P, 1.0
            else:
                up, r, s = pa, P / pa, -1.0
            b = self.b_ex
            if r <= b:
                phi = 1.0
            elif r <= LAMINAR_RATIO:
                x = (r - b) * self._inv_ex
                phi = math.sqrt(1.0 - x * x)
            else:
                phi = (1.0 - r) * self._lam_ex
            q_out = s * self.k_ex * up * phi
        return q_in, q_out

    def dP_dt(self, P: float, inlet_open: bool, exhaust_open: bool) -> float:
        """Time derivative of the absolute pressure, Pa/s."""
        q_in, q_out = self.mass_flows(P, inlet_open, exhaust_open)
        return self.nrt * (q_in - q_out) / (self.v0_minus + self.c * P + self.n * self.c * P)

    # -- integration

    def _advance(self, T: float, inlet_open: bool, exhaust_open: bool) -> None:
        """Advance by T seconds with fixed valve states (Heun, sub-steps <= max_substep_s)."""
        if T <= 0.0 or not (inlet_open or exhaust_open):
            return
        n = int(T / self.h_max - 1e-9) + 1
        h = T / n
        P = self.P
        f = self.dP_dt
        for _ in range(n):
            k1 = f(P, inlet_open, exhaust_open)
            k2 = f(P + h * k1, inlet_open, exhaust_open)
            P += 0.5 * h * (k1 + k2)
        # the reachable range with these two sources; guards against round-off only
        if P < self.pa:
            P = self.pa
        elif P > self.ps:
            P = self.ps
        self.P = P

    def step(self, inlet_open_s: float, exhaust_open_s: float) -> float:
        """Advance one tick; each valve is open for the first ``*_open_s`` seconds of it.

        Returns the new gauge pressure (Pa).
        """
        dt = self.dt
        ti = inlet_open_s if inlet_open_s < dt else dt
        te = exhaust_open_s if exhaust_open_s < dt else dt
        if ti <= 0.0 and te <= 0.0:
            return self.P - self.pa
        if ti == te:
            self._advance(ti, True, True)
        elif ti < te:
            self._advance(ti, True, True)
            self._advance(te - ti, False, True)
        else:
            self._advance(te, True, True)
            self._advance(ti - te, True, False)
        return self.P - self.pa


def counts_to_pa(counts: float, sensor: SensorConfig) -> float:
    """ADC counts -> gauge Pa, the firmware's formula (see the module docstring)."""
    n = sensor.full_scale_counts
    span = sensor.v_max_frac - sensor.v_min_frac
    return (counts / n - sensor.v_min_frac) / span * sensor.p_max_pa


def pa_to_counts(p_gauge_pa: float, sensor: SensorConfig) -> int:
    """Gauge Pa -> ADC counts without noise (rounded, clipped to the ADC range)."""
    n = sensor.full_scale_counts
    x = (sensor.v_min_frac + (sensor.v_max_frac - sensor.v_min_frac) * p_gauge_pa
         / sensor.p_max_pa) * n
    if x <= 0.0:
        return 0
    if x >= n:
        return n
    return int(x + 0.5)


class PressureSensor:
    """Pressure sensor + ADC: gauge Pa -> counts with Gaussian noise and quantisation.

    Parameters
    ----------
    sensor : SensorConfig
    rng : random.Random
        Source of the noise (seeded by the caller, for reproducible runs).
    """

    def __init__(self, sensor: SensorConfig, rng: random.Random):
        self.cfg = sensor
        self.rng = rng
        n = sensor.full_scale_counts
        self.full = n
        self.offset = sensor.v_min_frac * n
        self.gain = (sensor.v_max_frac - sensor.v_min_frac) * n / sensor.p_max_pa  # counts/Pa
        self.sigma = sensor.noise_pa

    def counts(self, p_gauge_pa: float) -> int:
        x = self.offset + self.gain * (p_gauge_pa + self.rng.gauss(0.0, self.sigma)
                                       if self.sigma > 0.0 else p_gauge_pa)
        if x <= 0.0:
            return 0
        if x >= self.full:
            return self.full
        return int(x + 0.5)
