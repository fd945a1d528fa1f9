"""Runout: repeatable (RRO, per track) and non-repeatable (NRRO) disturbances, in nm.

RRO of a track is a sum of spindle harmonics k = 1..H (H = sectors/2 - 1),
    d_RRO[k] = Σ_h a_h cos(2π h k/S) + b_h sin(2π h k/S),   S = sectors per revolution,
whose coefficients come from three parts (:class:`RROSpec`):
  * eccentricity and spindle harmonics 1×-3× in the IEEJ benchmark ratio 1 : 0.2 : 0.04,
    coherent over the whole disk (correlation length ``spindle_corr_tracks``);
  * a broadband written-in part over all harmonics, correlated only between nearby tracks
    (``written_in_corr_tracks``): Nishina & Fujimoto II-C, Wu & Tomizuka's adjacent-track argument;
  * optional mid-frequency lines (Thum et al.'s 700 Hz and 2 kHz), coherent like the spindle part.
Across tracks each coefficient is a stationary Gaussian process over the track index with
correlation ρ(Δ) = exp(-|Δ|/ℓ), realized by random Fourier features (Cauchy frequencies), so any
track index maps to its runout deterministically from the seed without generating other tracks.

NRRO (:class:`NRROSpec`): white position-sensor noise, white torque noise at the plant input, and
disk-flutter/suspension modes as lightly damped second-order filters of unit white noise,
output disturbances, by default the IEEJ benchmark's, scaled by one factor per drive so that
σ(RPES)/σ(NRPES) on the nominal loop without compensation equals ``rpes_nrpes_ratio``.
"""

from __future__ import annotations

import math
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg as sla
from numba import njit

from . import lti
from .loop import closed_loop_noise_variances, dlyap_doubling

__all__ = ["RROSpec", "NRROSpec", "TrackRunout", "NRROModel", "RecordedRunout", "load_recorded"]

N_FEATURES = 32  # random Fourier features per coefficient: ρ(Δ) is exact in expectation

# cos of a feature's phase ω·track + θ, |ω·track| up to ~10⁷ rad: the argument reduced by
# n = round(x·2/π) with π/2 in three parts of 30 significant bits (n·part is exact for |n| < 2²³),
# then the minimax polynomials of fdlibm's k_cos.c and k_sin.c (Sun Microsystems) on
# [-π/4, π/4]: within 2 ulp of the C library's cos (tested), in a loop numba vectorizes. libm's
# cos takes ~10-25 ns an element; a track's table needs 12 736 of them (20-35 % of a
# track-following or seeking episode's time at B = 256 before, profiled).
_PIO2 = (1.570796325802803, 9.920935791635221e-10, 5.170182981794105e-19)
_2_OVER_PI = 0.6366197723675814
#: beyond it the reduction is not exact (|n| ≥ 2²²): the C library's cos there
_FAST_COS_MAX = 2.0**22 * 1.5707963267948966
_COS = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
        -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)
_SIN = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
        2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)


@njit(cache=True)
def fast_cos(x: np.ndarray, out: np.ndarray) -> None:
    """out = cos(x) elementwise (1-D), within 2 ulp of ``np.cos`` (the reduction above)."""
    p1, p2, p3 = _PIO2
    c1, c2, c3, c4, c5, c6 = _COS
    s1, s2, s3, s4, s5, s6 = _SIN
    for i in range(x.shape[0]):
        v = x[i]
        n = math.floor(v * _2_OVER_PI + 0.5)
        r = ((v - n * p1) - n * p2) - n * p3
        z = r * r
        c = 1.0 - 0.5 * z + z * z * (c1 + z * (c2 + z * (c3 + z * (c4 + z * (c5 + z * c6)))))
        sn = r + r * z * (s1 + z * (s2 + z * (s3 + z * (s4 + z * (s5 + z * s6)))))
        q = n - 4.0 * math.floor(n * 0.25)  # the quadrant: cos(r + qπ/2) = c, -s, -c, s
        val = sn if (q == 1.0 or q == 3.0) else c
        out[i] = -val if (q == 1.0 or q == 2.0) else val
    for i in range(x.shape[0]):  # rare: a feature frequency far in the Cauchy tail
        if not abs(x[i]) < _FAST_COS_MAX:
            out[i] = math.cos(x[i])


@njit(cache=True)
def _feature_sums(om: np.ndarray, th: np.ndarray, track: float) -> np.ndarray:
    """Σ_j cos(ω_ij·track + θ_ij) for each row i (the features summed in order)."""
    n, m = om.shape
    arg = np.empty(n * m)
    for i in range(n):
        for j in range(m):
            arg[i * m + j] = om[i, j] * track + th[i, j]
    c = np.empty(n * m)
    fast_cos(arg, c)
    out = np.zeros(n)
    for i in range(n):
        acc = 0.0
        for j in range(m):
            acc += c[i * m + j]
        out[i] = acc
    return out


@dataclass(frozen=True)
class RROSpec:
    """RRO spectrum. Amplitudes are in track pitches (the drive's ``track_pitch_nm`` converts).

    ecc_amplitude_tracks: amplitude of the 1× component (nm = × pitch); 2× and 3× follow
        ``ecc_ratios``. written_in_rms_tracks: RMS of the broadband written-in part over a
        revolution; written_in_corner_hz: None for a flat (white) written-in spectrum over the
        harmonics, else a first-order roll-off above this frequency (amplitude ∝ 1/√(1 + (f/fc)²),
        the RMS kept). lines: (frequency Hz, amplitude in tracks) of mid-frequency components,
        each snapped to the nearest spindle harmonic.
    """

    ecc_amplitude_tracks: float = 0.5
    ecc_ratios: tuple[float, ...] = (1.0, 0.2, 0.04)
    written_in_rms_tracks: float = 0.03
    written_in_corr_tracks: float = 300.0
    spindle_corr_tracks: float = 1.0e5
    spindle_variation: float = 0.05  # relative RMS change of the coherent part across the disk
    lines: tuple[tuple[float, float], ...] = ()
    written_in_corner_hz: float | None = None

    def __post_init__(self) -> None:
        for name in ("ecc_amplitude_tracks", "written_in_rms_tracks", "spindle_variation"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"RROSpec.{name} must be >= 0, got {v}")
        for name in ("written_in_corr_tracks", "spindle_corr_tracks"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"RROSpec.{name} must be > 0 tracks, got {v}")
        c = self.written_in_corner_hz
        if c is not None and not (math.isfinite(c) and c > 0):
            raise ValueError(f"RROSpec.written_in_corner_hz must be None or > 0 Hz, got {c}")
        for f, a in self.lines:
            if not (f > 0 and a >= 0):
                raise ValueError(f"RROSpec.lines entries must be (freq_hz > 0, amplitude >= 0), got {(f, a)}")


# IEEJ benchmark NRRO (Td-independent part): modes in Hz, ζ, A (tracks).
IEEJ_NRRO_MODES = (
    (750.0, 0.01, 0.09), (780.0, 0.01, 0.17), (900.0, 0.01, 0.20), (1020.0, 0.01, 0.17),
    (1080.0, 0.005, 0.06), (1230.0, 0.01, 0.09), (1800.0, 0.005, 0.06), (3000.0, 0.002, 0.06),
    (5000.0, 0.002, 0.12),
)


@dataclass(frozen=True)
class NRROSpec:
    """NRRO sources before the per-drive scale: sensor noise 1σ (tracks), torque noise 1σ (A of
    the IEEJ plant, converted to the drive's input through the ratio of acceleration constants),
    and modes (Hz, ζ, A in tracks): A·√(2Ts)·2ζω²/(s² + 2ζωs + ω²) of unit-intensity white noise,
    sampled exactly (Van Loan); ``modes=None`` takes the drive preset's ``nrro_modes`` (IEEJ's
    by default). ``rpes_nrpes_ratio`` sets the overall scale; ``scale`` overrides it."""

    sensor_sigma_tracks: float = 1.5e-2
    force_sigma_A: float = 1.0e-4
    modes: tuple[tuple[float, float, float], ...] | None = None
    rpes_nrpes_ratio: float = 0.77
    scale: float | None = None

    def __post_init__(self) -> None:
        if not (0.05 <= self.rpes_nrpes_ratio <= 20.0):
            raise ValueError(f"NRROSpec.rpes_nrpes_ratio must be in [0.05, 20], got {self.rpes_nrpes_ratio}")
        if self.scale is not None and not (math.isfinite(self.scale) and self.scale >= 0):
            raise ValueError(f"NRROSpec.scale must be >= 0, got {self.scale}")
        for name in ("sensor_sigma_tracks", "force_sigma_A"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"NRROSpec.{name} must be >= 0")


# IEEJ acceleration constant Kf/m in nm/(A s²): the reference for converting torque noise.
_IEEJ_ACCEL_NM = 0.9512 / 1e-3 * 1e9


def accel_constant(drive, f_hz: float = 300.0) -> float:
    """|P(j2πf)|·(2πf)² at a frequency in the rigid-body range: nm/(input unit · s²)."""
    w = 2 * math.pi * f_hz
    return float(abs(lti.freqresp(drive.plant_c, f_hz)[0]) * w * w)


# ---- RRO --------------------------------------------------------------------------------------
#: RRO tables kept per disk surface (a table is sectors × 8 bytes: 1024 of thum2009's are 3.3 MB)
TABLE_CACHE = 1024


_SURFACES: dict[tuple, TrackRunout] = {}


def surface(drive, spec: RROSpec = RROSpec(), seed: int = 0) -> TrackRunout:
    """The :class:`TrackRunout` of ``drive``'s disk surface ``seed``, shared by every caller in this
    process that asks for the same drive spec, RRO spec and seed (with its table cache; the last
    32 surfaces kept): a surface depends on nothing else of the drive."""
    key = (drive.spec, spec, int(seed))
    if key not in _SURFACES:
        if len(_SURFACES) >= 32:
            del _SURFACES[next(iter(_SURFACES))]
        _SURFACES[key] = TrackRunout(drive, spec, seed)
    return _SURFACES[key]


class TrackRunout:
    """Per-track RRO of one disk surface: ``table(track)`` gives one revolution (nm per sector)."""

    def __init__(self, drive, spec: RROSpec = RROSpec(), seed: int = 0) -> None:
        self.drive, self.spec, self.seed = drive, spec, int(seed)
        S = drive.spec.sectors
        self.sectors = S
        self.H = S // 2 - 1 if S % 2 == 0 else (S - 1) // 2
        pitch = drive.spec.track_pitch_nm
        fr = drive.spec.spindle_hz
        H = self.H
        # coherent (spindle) coefficient std per harmonic, written-in std per harmonic (nm)
        coh = np.zeros(H)
        for i, r in enumerate(spec.ecc_ratios[:H]):
            coh[i] = spec.ecc_amplitude_tracks * r * pitch
        self._ecc_amp = coh.copy()
        for f, a in spec.lines:
            h = int(round(f / fr))
            if not 1 <= h <= H:
                raise ValueError(f"RROSpec.lines: {f} Hz is not a harmonic in 1..{H} of {fr:g} Hz")
            coh[h - 1] = math.hypot(coh[h - 1], a * pitch)
        # written-in: RMS over a revolution = sqrt(Σ σ_h²) for cos/sin coefficients of std σ_h
        shape = np.ones(H)
        if spec.written_in_corner_hz is not None:
            shape = 1.0 / np.sqrt(1.0 + (fr * np.arange(1, H + 1) / spec.written_in_corner_hz) ** 2)
        wi = spec.written_in_rms_tracks * pitch * shape / math.sqrt(np.sum(shape**2))
        self.coherent_amp, self.written_in_std = coh, wi
        ss = np.random.SeedSequence([self.seed, 0x5252_4F])  # "RRO"
        g_mean, g_coh, g_wi = (np.random.Generator(np.random.PCG64(s)) for s in ss.spawn(3))
        # coherent part: a disk-wide amplitude and phase per harmonic, plus a slow variation
        phase = g_mean.uniform(0, 2 * np.pi, H)
        self._coh_mean = np.concatenate([coh * np.cos(phase), coh * np.sin(phase)])
        self._coh_idx = np.nonzero(self._coh_mean)[0]  # only these coefficients vary coherently
        self._coh_feat = self._features(g_coh, len(self._coh_idx), spec.spindle_corr_tracks)
        self._wi_feat = self._features(g_wi, 2 * H, spec.written_in_corr_tracks)
        k = np.arange(S)
        ang = 2 * np.pi * np.outer(k, np.arange(1, H + 1)) / S
        self._basis = np.hstack([np.cos(ang), np.sin(ang)])  # (S, 2H)
        self._tables: dict[int, np.ndarray] = {}

    @staticmethod
    def _features(g: np.random.Generator, n: int, ell: float):
        # exp(-|Δ|/ℓ) has spectral density Cauchy(0, 1/ℓ); each coefficient gets N_FEATURES
        om = g.standard_cauchy((n, N_FEATURES)) / ell
        th = g.uniform(0, 2 * np.pi, (n, N_FEATURES))
        return om, th

    @staticmethod
    def _gp(feat, track: float) -> np.ndarray:
        om, th = feat
        return math.sqrt(2.0 / N_FEATURES) * _feature_sums(om, th, float(track))

    def coefficients(self, track: int) -> np.ndarray:
        """[a_1..a_H, b_1..b_H] in nm for ``track`` (any integer ≥ 0)."""
        if track < 0:
            raise ValueError(f"track must be >= 0, got {track}")
        coh = self._coh_mean.copy()
        coh[self._coh_idx] *= 1.0 + self.spec.spindle_variation * self._gp(self._coh_feat, track)
        return coh + self.written_in_coefficients(track)

    def written_in_coefficients(self, track: int) -> np.ndarray:
        """The written-in part alone (nm)."""
        return np.concatenate([self.written_in_std, self.written_in_std]) * self._gp(self._wi_feat, track)

    def table(self, track: int) -> np.ndarray:
        """One revolution of RRO at the servo sectors of ``track`` (nm), sector 0 first (read-only:
        the last ``TABLE_CACHE`` tracks' tables are kept, since episodes that replay a seed, or
        score several policies on the same seeds, come back to the same tracks)."""
        track = int(track)
        t = self._tables.pop(track, None)
        if t is None:
            t = self._basis @ self.coefficients(track)
            t.setflags(write=False)
            if len(self._tables) >= TABLE_CACHE:
                del self._tables[next(iter(self._tables))]
        self._tables[track] = t  # the most recently used last
        return t

    def harmonic_variance(self, lines: bool = True) -> np.ndarray:
        """Expected per-harmonic variance (nm²) of the RRO, averaged over tracks: (H,); without
        the mid-frequency ``lines`` if ``lines=False``."""
        # a·cos + b·sin has power (a² + b²)/2: amp²/2 for the coherent part (times the mean
        # square 1 + v² of its slow variation), σ² for independent a, b of std σ
        v = self.spec.spindle_variation
        coh = self.coherent_amp if lines else self._ecc_amp
        return coh**2 * (1 + v * v) / 2 + self.written_in_std**2

    def harmonic_freqs_hz(self) -> np.ndarray:
        return self.drive.spec.spindle_hz * np.arange(1, self.H + 1)


# ---- NRRO -------------------------------------------------------------------------------------

def van_loan(A: np.ndarray, B: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact sampling of x' = A x + B w, w continuous white noise of unit intensity:
    returns Φ = e^{AT} and Q = ∫_0^T e^{As} B Bᵀ e^{Aᵀs} ds (Van Loan 1978)."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n], M[:n, n:], M[n:, n:] = -A, B @ B.T, A.T
    E = sla.expm(M * T)
    Phi = E[n:, n:].T
    return Phi, Phi @ E[:n, n:]


class NRROModel:
    """Discrete NRRO generators for one drive (all stationary, zero mean).

    Attributes (after scaling): ``sensor_sigma_nm`` (PES rate), ``force_sigma`` (input unit, input
    rate), ``mode_blocks`` = (Φ (M,2,2), L (M,2,2), C (M,2)): per mode x[k+1] = Φx[k] + L w[k],
    d = C x (nm, PES rate), and ``scale`` — the factor applied to every source.
    """

    def __init__(self, drive, spec: NRROSpec = NRROSpec(), rro: TrackRunout | None = None) -> None:
        self.drive, self.spec = drive, spec
        pitch = drive.spec.track_pitch_nm
        Ts = drive.Ts
        base_sensor = spec.sensor_sigma_tracks * pitch
        base_force = spec.force_sigma_A * _IEEJ_ACCEL_NM / accel_constant(drive)
        blocks = []
        modes = spec.modes if spec.modes is not None else drive.spec.nrro_modes
        for f, z, a in (IEEJ_NRRO_MODES if modes is None else modes):
            w = 2 * math.pi * f
            A = np.array([[0.0, 1.0], [-w * w, -2 * z * w]])
            B = np.array([[0.0], [1.0]])
            C = np.array([[a * math.sqrt(2 * Ts) * 2 * z * w * w * pitch, 0.0]])
            Phi, Q = van_loan(A, B, Ts)
            L = np.linalg.cholesky(Q + 1e-300 * np.eye(2))
            blocks.append((Phi, L, C))
        M = len(blocks)
        Phi = np.array([b[0] for b in blocks]).reshape(M, 2, 2)
        C = np.array([b[2][0] for b in blocks]).reshape(M, 2)
        self._blocks = (Phi, np.array([b[1] for b in blocks]).reshape(M, 2, 2), C)
        self._base = (base_sensor, base_force)
        # one white source for all modes: the innovations (spectral-factor) form
        # x[k+1] = Φx[k] + G e[k], d[k] = C x[k] + e[k], σ_e² = CPCᵀ + r, from the filter DARE;
        # same Gaussian process as the sum of independently driven modes, 1 draw per sample.
        if M:
            Pd, Ld, Cd = self.dense(self._blocks)
            Q = Ld @ Ld.T
            var_d = float((Cd @ dlyap_doubling(Pd, Q) @ Cd.T)[0, 0])
            r = 1e-10 * var_d
            P = sla.solve_discrete_are(Pd.T, Cd.T, Q, np.array([[r]]))
            se2 = float((Cd @ P @ Cd.T)[0, 0]) + r
            G = (Pd @ P @ Cd.T / se2).reshape(M, 2)
            self._innov = (G, math.sqrt(se2))
        else:
            self._innov = (np.zeros((0, 2)), 0.0)
        if spec.scale is not None:
            self.scale = spec.scale
        else:
            rro = rro or TrackRunout(drive)
            self.scale = self.calibrate(rro, spec.rpes_nrpes_ratio)
        s = self.scale
        self.sensor_sigma_nm = s * base_sensor
        self.force_sigma = s * base_force
        Phi, L, C = self._blocks
        self.mode_blocks = (Phi, s * L, C)  # per-mode 2×2 blocks driven independently (exact)
        G, se = self._innov
        #: (Φ (M,2,2), G (M,2), C (M,2), σ_e nm): the innovations form the simulator runs
        self.mode_innovations = (Phi, G, C, s * se)

    @staticmethod
    def dense(blocks) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Block-diagonal (Φ, L, C) of per-mode blocks, for analysis."""
        Phi, L, C = blocks
        if len(Phi) == 0:
            return np.zeros((0, 0)), np.zeros((0, 0)), np.zeros((1, 0))
        return sla.block_diag(*Phi), sla.block_diag(*L), C.reshape(1, -1)

    def nrpes_variance(self, addon=None) -> float:
        """Exact stationary σ²(NRPES) (nm²) of this model on the drive's loop (frozen add-on)."""
        return closed_loop_noise_variances(self.drive, self.sensor_sigma_nm, self.force_sigma,
                                           self.dense(self.mode_blocks), addon)

    def nrpes_sigma_unscaled(self) -> float:
        """σ(NRPES) in nm on the nominal loop without add-on for scale 1, exact (Lyapunov)."""
        sensor, force = self._base
        return math.sqrt(closed_loop_noise_variances(self.drive, sensor, force, self.dense(self._blocks)))

    def calibrate(self, rro: TrackRunout, ratio: float) -> float:
        """The scale that makes E[σ(RPES)]/σ(NRPES) = ratio on the uncompensated nominal loop,
        for the drive's own RRO: eccentricity and written-in. Mid-frequency ``lines`` are left out
        (they are the disturbance a compensator is asked to remove; NRRO is a property of the
        drive and does not grow with them)."""
        S = self.drive.sensitivity(rro.harmonic_freqs_hz())
        rpes = math.sqrt(float(np.sum(rro.harmonic_variance(lines=False) * np.abs(S) ** 2)))
        n1 = self.nrpes_sigma_unscaled()
        return rpes / (ratio * n1) if n1 > 0 else 0.0


# ---- recorded runout ---------------------------------------------------------------------------
@dataclass(frozen=True)
class RecordedRunout:
    """A user's measured runout: ``rro`` (tracks × sectors, nm) with ``track_ids``, optional
    ``nrro`` (tracks × samples, nm, output disturbance at the PES rate)."""

    rro: np.ndarray
    track_ids: np.ndarray
    nrro: np.ndarray | None = field(default=None)

    def table(self, track: int) -> np.ndarray:
        idx = np.nonzero(self.track_ids == track)[0]
        if not len(idx):
            raise ValueError(f"track {track} is not in the recording; tracks: {self.track_ids.tolist()[:10]}...")
        return self.rro[idx[0]]


#: recorded runout beyond this many track pitches is not a measurement of a track-following drive
#: (its head would be on another track): refused rather than simulated
MAX_RECORDED_PITCHES = 10.0


def _real_array(path: Path, name: str, a) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype.kind not in "fiu":
        raise ValueError(f"{path}: {name!r} must hold real numbers, got dtype {a.dtype}")
    return a.astype(np.float64)


def load_recorded(path: str | Path, sectors: int, pitch_nm: float) -> RecordedRunout:
    """Load recorded runout for a drive with ``sectors`` sectors and a track pitch of
    ``pitch_nm``.

    Schema — ``.npz``: ``rro`` float array (n_tracks, sectors) in nm; optional ``track_ids`` int
    (n_tracks,) (default 0..n-1); optional ``nrro`` float (n_tracks, n_samples) in nm.
    ``.csv``: one row per track, first column the track id, then ``sectors`` RRO values in nm; a
    header line starting with ``#`` is skipped. No padding or truncation: every mismatch raises a
    ValueError naming the file and the problem — an unreadable file (empty, truncated, of another
    format, pickled objects), a missing, empty, complex or non-finite array, a wrong shape, track
    ids that are not distinct integers in [0, 2^53), values beyond ±MAX_RECORDED_PITCHES pitches.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"recorded runout file not found: {path}")
    if path.is_dir():
        raise ValueError(f"{path}: a folder; recorded runout is one .npz or .csv file")
    if not (isinstance(pitch_nm, int | float | np.floating) and math.isfinite(pitch_nm) and pitch_nm > 0):
        raise ValueError(f"{path}: pitch_nm (the drive's track pitch) must be a finite number > 0, got {pitch_nm!r}")
    nrro = None
    if path.suffix == ".npz":
        try:
            z = np.load(path, allow_pickle=False)
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise ValueError(f"{path}: not a readable .npz file (it holds a single array, not named ones)")
            with z:
                if "rro" not in z:
                    raise ValueError(f"{path}: missing array 'rro' (n_tracks, sectors) in nm")
                rro = _real_array(path, "rro", z["rro"])
                ids = _real_array(path, "track_ids", z["track_ids"]) if "track_ids" in z else np.arange(len(rro))
                nrro = _real_array(path, "nrro", z["nrro"]) if "nrro" in z else None
        except ValueError as e:
            if str(e).startswith(str(path)):
                raise
            raise ValueError(f"{path}: not a readable .npz of numeric arrays ({e})") from None
        except (OSError, EOFError, KeyError, zipfile.BadZipFile) as e:  # truncated or not a zip archive at all
            raise ValueError(f"{path}: not a readable .npz file ({type(e).__name__}: {e})") from None
    elif path.suffix == ".csv":
        try:
            with warnings.catch_warnings():  # an empty file is refused below, in our words
                warnings.filterwarnings("ignore", message="loadtxt: input contained no data")
                data = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
        except (ValueError, UnicodeDecodeError) as e:
            raise ValueError(f"{path}: not a numeric CSV ({e})") from None
        if data.size == 0:
            raise ValueError(f"{path}: the CSV holds no track")
        ids, rro = data[:, 0], data[:, 1:]
    else:
        raise ValueError(f"{path}: recorded runout must be .npz or .csv, got {path.suffix!r}")
    if rro.ndim != 2:
        raise ValueError(f"{path}: 'rro' must be 2-D (n_tracks, sectors), got shape {rro.shape}")
    if rro.shape[0] == 0:
        raise ValueError(f"{path}: 'rro' holds no track")
    if rro.shape[1] != sectors:
        raise ValueError(f"{path}: 'rro' has {rro.shape[1]} sectors per track, the drive has {sectors}")
    if not np.all(np.isfinite(rro)):
        bad = np.argwhere(~np.isfinite(rro))[0]
        raise ValueError(f"{path}: 'rro' has a non-finite value at track row {bad[0]}, sector {bad[1]}")
    bound = MAX_RECORDED_PITCHES * pitch_nm
    if np.max(np.abs(rro)) > bound:
        bad = np.unravel_index(np.argmax(np.abs(rro)), rro.shape)
        raise ValueError(f"{path}: 'rro' reaches {rro[bad]:.4g} nm at track row {bad[0]}, sector {bad[1]}: beyond "
                         f"±{MAX_RECORDED_PITCHES:g} track pitches ({bound:g} nm); is it in nm?")
    ids = np.asarray(ids)
    if (ids.ndim != 1 or not np.all(np.isfinite(ids)) or np.any(ids != np.round(ids)) or np.any(ids < 0)
            or np.any(ids >= 2.0**53) or len(np.unique(ids)) != len(ids)):
        raise ValueError(f"{path}: track ids must be distinct integers in [0, 2^53)")
    if len(ids) != len(rro):
        raise ValueError(f"{path}: {len(ids)} track ids for {len(rro)} RRO rows")
    if nrro is not None:
        if nrro.ndim != 2 or nrro.shape[0] != len(rro) or nrro.shape[1] == 0:
            raise ValueError(f"{path}: 'nrro' must be (n_tracks={len(rro)}, n_samples >= 1), got {nrro.shape}")
        if not np.all(np.isfinite(nrro)):
            raise ValueError(f"{path}: 'nrro' has non-finite values")
        if np.max(np.abs(nrro)) > bound:
            raise ValueError(f"{path}: 'nrro' goes beyond ±{MAX_RECORDED_PITCHES:g} track pitches ({bound:g} nm)")
    return RecordedRunout(rro, ids.astype(np.int64), nrro)
