"""Wu & Tomizuka 2007, the manufacturing-stage scenario: estimate the written-in RRO of 20 tracks
for 8 revolutions each, with each method; score the estimate as a feedforward table by
Δσ(RPES) (eq. 32) and Δσ(RTPE) (eq. 38) over the tracks (mean and spread), Table I and Figs.
7, 10, 13, 14, 17-19.

Scenario choices (the paper's results are simulations whose plant, runout and noise it does not
publish), all here:
  * drive ``wu2007`` (7200 rpm, 180 sectors), its NRRO model; the RRO is the written-in part only
    (no spindle eccentricity: it is the drive's, not the servo writer's, and the inverse-sensitivity
    design that leaves f1-f3 out presumes as much);
  * each track's RRO scaled so σ(RPES)/σ(NRPES) spans the paper's 0.64-0.90 (eq. 29; targets
    evenly spaced in ``RATIO_TARGETS``, measured back from the simulated PES);
  * each track sits on its own production unit, a ±``PRODUCTION_SPREAD`` draw of resonance
    frequencies, dampings and loop gain, while every estimator is designed from the nominal model
    (how they are deployed; the open-loop inverse-sensitivity method is the one that relies on it);
  * the loop has settled on the track for ``WARMUP_REVS`` revolutions before the estimation starts
    at sector 0. Step sizes, r and K_r are in :mod:`hdd_rro_env.data.designs`, tuned on a disjoint set of
    tracks and units (``TUNING_SEED``), not on the ones scored here.

The paper's orderings are tested track by track: the ``paired_*`` rows are the mean difference of
two methods' Δσ over the 100 tracks of ``PAIRED_SEEDS`` (each track scored by both, so the spread
between tracks cancels) and its standard error; the paper's value is the difference of its Table I
entries.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...compensators import afc as A
from ...data import designs
from ...data.drives import PlantVariation
from ...simulation import lti
from ...simulation.loop import load_drive
from ...simulation.pes import pes_stats
from ...simulation.runout import NRROModel, NRROSpec, RROSpec, TrackRunout
from ...simulation.simulate import RunoutStream, ServoLoop
from . import Row

#: Table I (after 8 revolutions) and eq. 29.
PAPER = {"drpes_inverse_sensitivity_pct": -49.58, "drpes_repetitive_pct": -51.77,
         "drpes_fxlms_kalman_pct": -51.41, "drpes_mfxlms_kalman_pct": -58.92,
         "rpes_nrpes_ratio_min": 0.64, "rpes_nrpes_ratio_mean": 0.77, "rpes_nrpes_ratio_max": 0.90}
N_TRACKS = 20
REVS = 8
WARMUP_REVS = 3
RATIO_REVS = 64  # revolutions of the uncompensated loop behind the measured ratio
RATIO_TARGETS = np.linspace(0.66, 0.88, N_TRACKS)
PRODUCTION_SPREAD = 0.10
SCENARIO_SEED = 2007
TUNING_SEED = 99
METHODS = {  # row name -> design (None: inverse sensitivity, open loop)
    "inverse_sensitivity": None,
    "repetitive": designs.WU2007_REPETITIVE,
    "fxlms_kalman": designs.WU2007_FXLMS_KALMAN,
    "mfxlms_kalman": designs.WU2007_MFXLMS_KALMAN,
}
#: Figs. 17-18: MFX-LMS + Kalman with each regressor scored by Δσ(RTPE): the impulse train as in
#: section III, the same tuned for Δσ(RTPE) like the rectangular wave, the rectangular wave
RTPE_REGRESSORS = {"impulse": designs.WU2007_MFXLMS_KALMAN, "impulse_rtpe_tuned": designs.WU2007_MFXLMS_KALMAN_RTPE,
                   "rectangular": designs.WU2007_MFXLMS_KALMAN_RECT}
#: scenario seeds (the scored one first, all disjoint from TUNING_SEED) over which the orderings are
#: tested track by track: 100 paired tracks resolve differences of about one point
PAIRED_SEEDS = (SCENARIO_SEED, 1, 2, 3, 4)
PAIRED = (("mfxlms_kalman", "inverse_sensitivity"), ("mfxlms_kalman", "repetitive"),
          ("mfxlms_kalman", "fxlms_kalman"), ("rtpe_rectangular", "rtpe_impulse"),
          ("rtpe_rectangular", "rtpe_impulse_rtpe_tuned"))
FIG19_CUT_HZ = 5000.0


@dataclass
class Scenario:
    """The 20 tracks: nominal drive (the designs' model), the production units with their true S
    at the harmonics (``S_units``, one row per unit), runout, scales."""

    nominal: object
    units: list
    S_units: np.ndarray
    rro: TrackRunout
    nrro: NRROModel
    tracks: list[int]
    scales: np.ndarray
    seed: int

    def table(self, i: int) -> np.ndarray:
        """True RRO of track i (nm per sector)."""
        return self.scales[i] * self.rro.table(self.tracks[i])

    def response(self, i: int, kind: str, x: np.ndarray) -> np.ndarray:
        """Periodic response of unit i's S (``"S"``: RPES, eq. 30) or T (``"T"``: RTPE, eq. 33)."""
        S = self.S_units[i]
        return A.periodic_response(S if kind == "S" else 1.0 - S, x)

    def delta_sigma_pct(self, i: int, d_hat: np.ndarray, kind: str = "S") -> float:
        """Eq. 32 (kind "S") or eq. 38 (kind "T") for track i with the estimate ``d_hat``."""
        d = self.table(i)
        return 100.0 * (np.std(self.response(i, kind, d - d_hat)) / np.std(self.response(i, kind, d)) - 1.0)

    def loop(self, afc: A.AFC | None, seed_offset: int = 0) -> ServoLoop:
        streams = [RunoutStream(self.nominal, self.rro, self.nrro, seed=self.seed * 1000 + seed_offset + i,
                                track=t, rro_scale=s) for i, (t, s) in enumerate(zip(self.tracks, self.scales))]
        return ServoLoop(self.units, afc, streams=streams)


def scenario(seed: int = SCENARIO_SEED, n_tracks: int = N_TRACKS, nrro_modes=None) -> Scenario:
    """Build the scenario's tracks and units from ``seed`` (TUNING_SEED gives the tuning set);
    ``nrro_modes`` overrides the drive's NRRO modes (``()``: broadband NRRO only)."""
    nominal = load_drive("wu2007")
    g = np.random.default_rng(seed)
    p = PRODUCTION_SPREAD
    units = [load_drive("wu2007", PlantVariation(*(1.0 + g.uniform(-p, p, 3)))) for _ in range(n_tracks)]
    rro = TrackRunout(nominal, RROSpec(ecc_amplitude_tracks=0.0), seed)
    nrro = NRROModel(nominal, NRROSpec(modes=nrro_modes), rro)
    tracks = sorted(int(t) for t in g.choice(200_000, n_tracks, replace=False))  # far apart: independent
    sig_n = np.sqrt(nrro.nrpes_variance())
    f = A.harmonic_freqs_hz(nominal)
    S_units = np.array([lti.freqresp(A.sensitivity_system(u), f) for u in units])
    targets = np.interp(np.arange(n_tracks), np.linspace(0, n_tracks - 1, N_TRACKS), RATIO_TARGETS)
    scales = [ratio * sig_n / np.std(A.periodic_response(S, rro.table(t)))
              for S, t, ratio in zip(S_units, tracks, g.permutation(targets))]
    return Scenario(nominal, units, S_units, rro, nrro, tracks, np.array(scales), seed)


def measured_ratios(scn: Scenario, revs: int = RATIO_REVS) -> np.ndarray:
    """σ(RPES)/σ(NRPES) of each track, from ``revs`` revolutions of the uncompensated loop."""
    loop = scn.loop(None, seed_offset=500)
    S = scn.nominal.spec.sectors
    loop.run(WARMUP_REVS * S)
    b = loop.run(revs * S)
    return np.array([pes_stats(b.y[i], S).rpes_nrpes_ratio for i in range(len(scn.tracks))])


def estimate(scn: Scenario, design: A.AFCDesign | None, revs: int = REVS, mu: float | None = None) -> np.ndarray:
    """Estimates after each revolution, shape (revs, tracks, S) in nm: the AFC's table (its
    Kalman estimate where it has one) or, for ``design=None``, the inverse-sensitivity estimate
    from the PES of the first l revolutions of the uncompensated loop."""
    S = scn.nominal.spec.sectors
    afc = A.AFC.for_drive(scn.nominal, design) if design is not None else None
    loop = scn.loop(afc)
    loop.run(WARMUP_REVS * S, afc={"mu": 0.0} if afc is not None else None)
    n = len(scn.tracks)
    out = np.zeros((revs, n, S))
    if afc is not None:
        loop.reset_stage("afc")
    else:
        H = A.inverse_sensitivity_gains(scn.nominal)
        pes = np.zeros((revs, n, S))
    for r in range(revs):
        b = loop.run(S, afc={"mu": mu} if afc is not None and mu is not None else None)
        if afc is None:
            pes[r] = b.y
            out[r] = [A.inverse_sensitivity_estimate(pes[: r + 1, i], H) for i in range(n)]
        else:  # a member that left the loop's limits has no estimate
            out[r] = [afc.table(loop, i) if loop.active[i] else np.full(S, np.nan) for i in range(n)]
    return out


def scores(scn: Scenario, est: np.ndarray, kind: str = "S") -> np.ndarray:
    """Δσ (%) per revolution and track, shape (revs, tracks); NaN where the estimator diverged."""
    return np.array([[scn.delta_sigma_pct(i, e[i], kind) if np.all(np.isfinite(e[i])) else np.nan
                      for i in range(est.shape[1])] for e in est])


def rtpe_estimates(scn: Scenario) -> dict[str, np.ndarray]:
    """:func:`estimate` of MFX-LMS + Kalman with each of :data:`RTPE_REGRESSORS`."""
    return {name: estimate(scn, design) for name, design in RTPE_REGRESSORS.items()}


def all_scores(scn: Scenario, rtpe: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """Δσ per revolution and track, (revs, tracks): Δσ(RPES) of each of :data:`METHODS`, and
    Δσ(RTPE) of MFX-LMS + Kalman with each of :data:`RTPE_REGRESSORS` (``rtpe_<name>``; from
    ``rtpe``, :func:`rtpe_estimates` of ``scn``, where given)."""
    out = {name: scores(scn, estimate(scn, design)) for name, design in METHODS.items()}
    for name, est in (rtpe or rtpe_estimates(scn)).items():
        out[f"rtpe_{name}"] = scores(scn, est, "T")
    return out


def revolutions_to(curve: np.ndarray, level_pct: float) -> float:
    """Revolutions (linear between the ends of revolutions 1, 2, ...) until the mean curve
    ``curve`` (revs,) first reaches ``level_pct``; NaN if it does not."""
    hit = np.nonzero(curve <= level_pct)[0]
    if hit.size == 0:
        return float("nan")
    j = int(hit[0])
    if j == 0:
        return 1.0
    return j + (curve[j - 1] - level_pct) / (curve[j - 1] - curve[j])


def paired_difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Mean of a - b over paired tracks and its standard error (points)."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return float(d.mean()), float(d.std(ddof=1) / np.sqrt(d.size))


def band_power_ratio(scn: Scenario, i: int, x: np.ndarray, f_lo_hz: float) -> float:
    """Power of ``x`` over that of track i's true RRO at the harmonics above ``f_lo_hz`` (Fig. 19:
    how much of the RRO there the estimate ``x`` holds)."""
    S = scn.nominal.spec.sectors
    k = A.harmonic_freqs_hz(scn.nominal) > f_lo_hz
    X, D = (np.abs(np.fft.fft(v)[1: S // 2 + 1][k]) ** 2 for v in (x, scn.table(i)))
    return float(X.sum() / D.sum())


def rows() -> list[Row]:
    scn = scenario()
    out: list[Row] = []
    ratios = measured_ratios(scn)
    rtpe = rtpe_estimates(scn)
    curves = {seed: all_scores(scn, rtpe) if seed == SCENARIO_SEED else all_scores(scenario(seed))
              for seed in PAIRED_SEEDS}
    per_seed = {seed: {k: v[-1] for k, v in c.items()} for seed, c in curves.items()}
    main = per_seed[SCENARIO_SEED]
    for name in METHODS:
        s = main[name]
        out.append(Row(f"drpes_{name}_pct", PAPER[f"drpes_{name}_pct"], float(np.mean(s)), "%"))
        out.append(Row(f"drpes_{name}_std_pct", None, float(np.std(s)), "% (spread over tracks)"))
    for stat in ("min", "mean", "max"):
        out.append(Row(f"rpes_nrpes_ratio_{stat}", PAPER[f"rpes_nrpes_ratio_{stat}"],
                       float(getattr(np, stat)(ratios)), "-"))
    # "to reduce RPES by half, MFX-LMS with Kalman filtering can shorten the estimation period by
    # 2 or 3 revolutions" (against the inverse-sensitivity method, which reaches -50 % at 8)
    half = {name: revolutions_to(curves[SCENARIO_SEED][name].mean(axis=1), -50.0) for name in METHODS}
    for name, revs in half.items():
        out.append(Row(f"revs_to_half_rpes_{name}", 8.0 if name == "inverse_sensitivity" else None, revs,
                       "revolutions until the mean Δσ(RPES) reaches -50 %"))
    out.append(Row("revs_saved_to_half_rpes_mfxlms_kalman", None,
                   half["inverse_sensitivity"] - half["mfxlms_kalman"], "revolutions, against inverse (paper: 2-3)"))
    for name in RTPE_REGRESSORS:
        out.append(Row(f"drtpe_{name}_pct", None, float(np.mean(main[f"rtpe_{name}"])),
                       f"% (MFX-LMS + Kalman, μ = {RTPE_REGRESSORS[name].mu:g})"))
    # the orderings, paired track by track over all the scenario seeds
    n = sum(len(v["mfxlms_kalman"]) for v in per_seed.values())
    pooled = {k: np.concatenate([v[k] for v in per_seed.values()]) for k in main}
    for a, b in PAIRED:
        m, se = paired_difference(pooled[a], pooled[b])
        paper = PAPER.get(f"drpes_{a}_pct", np.nan) - PAPER.get(f"drpes_{b}_pct", np.nan)
        q = f"paired_{a}_minus_{b}_pct"
        out.append(Row(q, None if np.isnan(paper) else round(paper, 2), m,
                       f"points, mean over {n} tracks ({len(PAIRED_SEEDS)} scenario seeds); < 0: {a} better"))
        out.append(Row(f"{q}_se", None, se, "points (standard error of the mean)"))
    for name, e in rtpe.items():
        hf = np.mean([band_power_ratio(scn, i, e[-1, i], FIG19_CUT_HZ) for i in range(len(scn.tracks))])
        out.append(Row(f"dhat_above_5khz_power_ratio_{name}", None, hf,
                       f"power of d̂ / of d at harmonics > {FIG19_CUT_HZ:g} Hz (Fig. 19)"))
    s_hat = A.fit_sensitivity_fir(scn.nominal, designs.WU2007_MFXLMS_KALMAN.s_taps)
    cond = A.mfx_condition(scn.nominal, s_hat)
    out.append(Row("mfx_condition_min_re", 0.5, cond.min_re_harmonics, "Re[Ŝ/S] on Ω, > 0.5 (eq. 28)"))
    worst = min(A.mfx_condition(u, s_hat, n_dense=0).min_re_harmonics for u in scn.units)
    out.append(Row("mfx_condition_min_re_units", 0.5, worst, "same, true S of the production units"))
    # the same comparison with broadband NRRO (sensor and torque noise, no disk-flutter modes)
    wide = scenario(nrro_modes=())
    for name, design in METHODS.items():
        s = scores(wide, estimate(wide, design))[-1]
        out.append(Row(f"drpes_{name}_broadband_nrro_pct", None, float(np.mean(s)), "% (no NRRO modes)"))
    # FX-LMS at the MFX-LMS step size: the delay-reduced bound of section II-B
    s = scores(scn, estimate(scn, designs.WU2007_FXLMS_KALMAN, mu=designs.WU2007_MFXLMS_KALMAN.mu))[-1]
    out.append(Row("drpes_fxlms_kalman_at_mfx_mu_pct", None, float(np.nanmean(np.clip(s, None, 1e4))),
                   f"% (μ = {designs.WU2007_MFXLMS_KALMAN.mu:g}; clipped at 1e4)"))
    return out


def figures(out_dir: Path) -> list[Path]:
    """Figs. 7, 10, 13, 14 (Δσ(RPES) vs revolutions, mean and spread over tracks), 17-18
    (Δσ(RTPE), impulse vs rectangular regressor), 19 (spectra of d and d̂), 11-12 (S, Ŝ and
    eq. 28)."""
    from .. import plots

    out_dir = Path(out_dir)
    scn = scenario()
    curves = {name: scores(scn, estimate(scn, d)) for name, d in METHODS.items()}
    paths = [plots.convergence_plot(curves, out_dir / "wu2007_figs7_10_13_14_rpes.png",
                                    "Wu & Tomizuka Figs. 7, 10, 13, 14: Δσ(RPES) vs revolutions", "Δσ(RPES) %")]
    rtpe = rtpe_estimates(scn)
    est_i, est_r = rtpe["impulse"], rtpe["rectangular"]
    rt = {label: scores(scn, rtpe[name], "T") for label, name in
          (("impulse train", "impulse"), ("impulse train, μ for RTPE", "impulse_rtpe_tuned"),
           ("rectangular wave", "rectangular"))}
    paths.append(plots.convergence_plot(rt, out_dir / "wu2007_figs17_18_rtpe.png",
                                        "Wu & Tomizuka Figs. 17-18: Δσ(RTPE), MFX-LMS + Kalman", "Δσ(RTPE) %"))
    S = scn.nominal.spec.sectors
    f = np.arange(S // 2 + 1) * scn.nominal.spec.spindle_hz  # DC first (the plot skips it)
    spec = {"d (true RRO)": np.abs(np.fft.fft(scn.table(0))[: S // 2 + 1]) * 2 / S,
            "d̂ impulse train": np.abs(np.fft.fft(est_i[-1, 0])[: S // 2 + 1]) * 2 / S,
            "d̂ rectangular wave": np.abs(np.fft.fft(est_r[-1, 0])[: S // 2 + 1]) * 2 / S}
    paths.append(plots.spectrum_plot({k: (f, v) for k, v in spec.items()}, out_dir / "wu2007_fig19_spectra.png",
                                     "Wu & Tomizuka Fig. 19: spectra of d and d̂ (first track)"))
    fd = np.geomspace(f[1], 0.5 / scn.nominal.Ts * 0.999, 2000)
    s_hat = A.fit_sensitivity_fir(scn.nominal, designs.WU2007_MFXLMS_KALMAN.s_taps)
    Sd = lti.freqresp(A.sensitivity_system(scn.nominal), fd)
    Sh = A.fir_response(s_hat, fd, scn.nominal.Ts)
    paths.append(plots.fir_model_plot(fd, Sd, Sh, out_dir / "wu2007_figs11_12_s_hat.png",
                                      "Wu & Tomizuka Figs. 11-12: S, its 10-tap FIR Ŝ, eq. 28"))
    return paths
