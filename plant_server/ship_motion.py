"""Six-DOF ship motion at the IMU: synthetic sea state 6, a CSV time series, or a level deck.

Synthetic motion (the papers used ShipMo3D, which we do not have): each DOF is an
independent random-phase realisation of the Bretschneider wave spectrum of the
papers' seaway (Hs 5 m, Tp 12.4 s; 7-DOF paper section 4.5, 9-DOF paper section 4),

    S(ω) = 5/16 · Hs² · ωp⁴ / ω⁵ · exp(-5/4 · (ωp/ω)⁴),   ωp = 2π / Tp,

sampled at jittered frequencies ω_k and shifted to the encounter frequency of a ship at
speed U heading μ into the sea, ωe = ω + ω² U cos μ / g. With 6 kt and 15° this puts the
spectral peak at 0.093 Hz, the roll/pitch/yaw frequency the papers report. ShipMo3D's
response amplitude operators are replaced by one damped second-order ship response per
DOF, |H(ωe)|² = 1 / ((1 − r²)² + (2ζr)²), r = ωe / ωe,peak (``response_damping`` ζ): a
120 m frigate hardly follows waves much shorter than itself, so its motion is narrow-band
around the encounter peak (without this, the raw wave tail near 1.5 rad/s would shake a
4 m payload pendulum at resonance). Each DOF is then scaled so that its RMS over the
calibration window equals Table 4. Values, rates and accelerations are
exact derivatives of the same sum of sines.

Conventions (protocol/SPEC.md section 2, 9-DOF paper eqs. (19)-(23)): surge positive
toward the bow, sway positive to port, heave up; roll positive port side up, pitch
positive bow down, yaw positive bow to port. SI units (m, rad).

CSV format: header ``t,surge,sway,heave,roll,pitch,yaw``; t in s strictly increasing,
translations in m, angles in rad; interpolated with cubic splines (rates and
accelerations from the spline). A bad file fails with its line and column.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from scipy.interpolate import CubicSpline

from .config import CONFIGS, PlantConfigError, read_toml

DOFS = ("surge", "sway", "heave", "roll", "pitch", "yaw")
G = 9.81
KNOT = 1852.0 / 3600.0


@dataclass(frozen=True)
class ShipSample:
    """Ship pose at the IMU and its derivatives: arrays of 6 in DOFS order (m, rad)."""

    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray


class ShipMotion(Protocol):
    mounting: tuple[float, float, float]

    def sample(self, t: float) -> ShipSample: ...


SCHEMA = {
    "spectrum": {"hs_m": "float", "tp_s": "float", "ship_speed_kn": "float", "heading_deg": "float",
                 "omega_min": "float", "omega_max": "float", "n_components": "int", "calibration_s": "float",
                 "seed": "int", "response_damping": "float"},
    "rms": {"surge_m": "float", "sway_m": "float", "heave_m": "float", "roll_deg": "float", "pitch_deg": "float",
            "yaw_deg": "float"},
    "mounting": {"x_B": "float", "y_B": "float", "z_B": "float"},
}


def bretschneider(omega: np.ndarray, hs: float, tp: float) -> np.ndarray:
    """Wave elevation spectral density S(ω), m²·s/rad."""
    wp = 2 * math.pi / tp
    w = np.asarray(omega, dtype=float)
    return 5.0 / 16.0 * hs**2 * wp**4 / w**5 * np.exp(-1.25 * (wp / w) ** 4)


def encounter_frequency(omega, speed: float, heading: float):
    """ωe = ω + ω² U cos μ / g for a ship heading μ into the waves (μ = 0: head seas)."""
    return omega + omega**2 * speed * math.cos(heading) / G


class SpectralShipMotion:
    """Sum-of-sines realisation, one independent phase set per DOF, RMS-calibrated."""

    def __init__(self, cfg: dict, seed: int | None = None) -> None:
        sp, rms = cfg["spectrum"], cfg["rms"]
        m = cfg["mounting"]
        self.mounting = (m["x_B"], m["y_B"], m["z_B"])
        self.seed = sp["seed"] if seed is None else seed
        rng = np.random.default_rng(self.seed)
        n = sp["n_components"]
        targets = np.array([rms["surge_m"], rms["sway_m"], rms["heave_m"], math.radians(rms["roll_deg"]),
                            math.radians(rms["pitch_deg"]), math.radians(rms["yaw_deg"])])
        speed, heading = sp["ship_speed_kn"] * KNOT, math.radians(sp["heading_deg"])
        we_peak = encounter_frequency(2 * math.pi / sp["tp_s"], speed, heading)
        zeta = sp["response_damping"]
        edges = np.linspace(sp["omega_min"], sp["omega_max"], n + 1)
        dw = edges[1] - edges[0]
        self.amp = np.zeros((6, n))
        self.freq = np.zeros((6, n))
        self.phase = np.zeros((6, n))
        for i in range(6):
            w = edges[:-1] + rng.uniform(0, dw, n)          # jitter: no repetition every 2π/Δω
            we = encounter_frequency(w, speed, heading)
            r = we / we_peak
            H2 = 1.0 / ((1 - r * r) ** 2 + (2 * zeta * r) ** 2)           # ship response (see module docstring)
            a = np.sqrt(2 * bretschneider(w, max(sp["hs_m"], 1e-12), sp["tp_s"]) * H2 * dw)
            self.freq[i] = we
            self.phase[i] = rng.uniform(0, 2 * math.pi, n)
            self.amp[i] = a
        # calibrate each DOF's RMS over [0, calibration_s]
        t = np.arange(0.0, sp["calibration_s"], 0.05)
        raw = self._eval(t, 0)
        r = np.sqrt(np.mean(raw**2, axis=1))
        scale = np.where(r > 0, targets / np.where(r > 0, r, 1.0), 0.0)
        self.amp *= scale[:, None]
        self.target_rms = targets

    def _eval(self, t, order: int) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        arg = self.freq[:, :, None] * t[None, None, :] + self.phase[:, :, None]
        w = self.freq[:, :, None]
        if order == 0:
            s = np.sin(arg)
        elif order == 1:
            s = w * np.cos(arg)
        else:
            s = -w**2 * np.sin(arg)
        return np.einsum("ij,ijk->ik", self.amp, s)

    def series(self, t) -> ShipSample:
        """Vectorised over times: arrays of shape (6, len(t))."""
        return ShipSample(self._eval(t, 0), self._eval(t, 1), self._eval(t, 2))

    def sample(self, t: float) -> ShipSample:
        arg = self.freq * t + self.phase
        s, c = np.sin(arg), np.cos(arg)
        a = self.amp
        return ShipSample((a * s).sum(1), (a * self.freq * c).sum(1), -(a * self.freq**2 * s).sum(1))


class BlockSampler:
    """Evaluates a ShipMotion at t = k·dt for consecutive steps k (the plant's physics steps).

    For the spectral motion it advances each component's phasor z = e^{i(ωt + φ)} by
    z ← z·e^{iωΔt} (1536 complex multiplies per step instead of 3072 sines) and recomputes
    z exactly every ``resync`` steps, so rounding cannot accumulate. Other motions are
    sampled directly. Same values as ``sample(k·dt)`` to ~1e-12.
    """

    def __init__(self, motion, dt: float, resync: int = 1000) -> None:
        self.motion, self.dt, self.resync = motion, dt, resync
        self._k = None
        self._spectral = isinstance(motion, SpectralShipMotion)
        if self._spectral:
            self._rot = np.exp(1j * motion.freq * dt)
            self._aw = motion.amp * motion.freq
            self._aw2 = motion.amp * motion.freq**2

    def at_step(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self._spectral:
            s = self.motion.sample(k * self.dt)
            return s.pos, s.vel, s.acc
        m = self.motion
        if self._k is not None and k == self._k + 1 and k % self.resync:
            self._z *= self._rot
        else:
            self._z = np.exp(1j * (m.freq * (k * self.dt) + m.phase))
        self._k = k
        zi, zr = self._z.imag, self._z.real
        return (m.amp * zi).sum(1), (self._aw * zr).sum(1), -(self._aw2 * zi).sum(1)


class CsvShipMotion:
    """Measured or externally simulated motion from a CSV file (format in the module docstring)."""

    def __init__(self, path: str | Path, mounting: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        path = Path(path)
        self.mounting = mounting
        rows = []
        try:
            with open(path, newline="") as f:
                reader = csv.reader(f)
                header = next(reader, None)
                want = ["t", *DOFS]
                if header is None or [h.strip() for h in header] != want:
                    raise PlantConfigError(f"{path}: line 1: header must be {','.join(want)}, got {header}")
                for line_no, row in enumerate(reader, start=2):
                    if not row or all(not c.strip() for c in row):
                        continue
                    if len(row) != 7:
                        raise PlantConfigError(f"{path}: line {line_no}: expected 7 columns, got {len(row)}")
                    vals = []
                    for col, cell in enumerate(row, start=1):
                        try:
                            v = float(cell)
                        except ValueError:
                            raise PlantConfigError(f"{path}: line {line_no}, column {col} ({want[col - 1]}): "
                                                   f"not a number: {cell!r}") from None
                        if not math.isfinite(v):
                            raise PlantConfigError(f"{path}: line {line_no}, column {col} ({want[col - 1]}): "
                                                   f"not finite: {cell!r}")
                        vals.append(v)
                    if rows and vals[0] <= rows[-1][0]:
                        raise PlantConfigError(f"{path}: line {line_no}, column 1 (t): time {vals[0]} does not "
                                               f"increase (previous {rows[-1][0]})")
                    rows.append(vals)
        except FileNotFoundError:
            raise PlantConfigError(f"{path}: file not found") from None
        if len(rows) < 4:
            raise PlantConfigError(f"{path}: need at least 4 data lines, got {len(rows)}")
        data = np.array(rows)
        self.t0, self.t1 = data[0, 0], data[-1, 0]
        self._spline = CubicSpline(data[:, 0], data[:, 1:], axis=0)

    def sample(self, t: float) -> ShipSample:
        tt = min(max(t, self.t0), self.t1)
        s = self._spline
        return ShipSample(s(tt), s(tt, 1), s(tt, 2))


class LevelDeck:
    mounting = (0.0, 0.0, 0.0)

    def sample(self, t: float) -> ShipSample:
        z = np.zeros(6)
        return ShipSample(z, z.copy(), z.copy())


def load_ship_motion(spec: str | Path, seed: int | None = None) -> ShipMotion:
    """'level', a ship TOML (configs/ship/*.toml, or a bare name), or a .csv file."""
    if str(spec) == "level":
        return LevelDeck()
    path = Path(spec)
    if path.suffix == ".csv":
        return CsvShipMotion(path)
    if not path.suffix:
        path = CONFIGS / "ship" / f"{spec}.toml"
    return SpectralShipMotion(read_toml(path, SCHEMA), seed)
