"""Compensator parameters exactly as the papers print them (data only). The environments' names for
them (``compensator=``) are registered by the family modules of :mod:`hdd_rro_env.compensators`."""

from __future__ import annotations

from .compensators.adaptive_repetitive import ARCDesign
from .compensators.afc import AFCDesign
from .compensators.group_filter import GroupFilterDesign, SubFilterSchedule
from .compensators.rptc import RPTCDesign

__all__ = ["THUM2009", "THUM2009_REMARK4", "THUM2009_REMARK5", "IEEJ2022_FANS", "GROUP_FILTERS",
           "DEFAULT_GROUP_FILTER", "AFC_DESIGNS", "ARC_DESIGNS",
           "RPTC_DESIGNS"]

#: Thum et al. eqs. 44-54: 700 Hz and 2 kHz sub-filters.
THUM2009 = GroupFilterDesign(
    name="thum2009",
    source="Thum et al. 2009, eqs. 44-54",
    subfilters=(
        SubFilterSchedule(700.0, K0=0.5, Kinf=0.15, zeta0=0.0445, zetainf=0.0133,
                          beta=231.0, gamma=400.0, lam=105.0, sigma=0.005, phi_deg=-37.0),
        SubFilterSchedule(2000.0, K0=0.3, Kinf=0.06, zeta0=0.0267, zetainf=0.0053,
                          beta=231.0, gamma=400.0, lam=105.0, sigma=0.005, phi_deg=-109.4),
    ),
)

#: Remark 4, eqs. 57-60: a 3 kHz sub-filter F_t^3.
THUM2009_REMARK4 = GroupFilterDesign(
    name="thum2009-remark4",
    source="Thum et al. 2009, Remark 4, eqs. 57-60",
    subfilters=(
        SubFilterSchedule(3000.0, K0=0.5, Kinf=0.06, zeta0=0.0628, zetainf=0.0075,
                          beta=200.0, gamma=300.0, lam=300.0, sigma=0.002, phi_deg=-148.4),
    ),
)

#: Remark 5, eqs. 61-64: a 1 kHz sub-filter F_t^4 near crossover. Eq. 63 prints ζ∞ = 0.00133
#: but subtracts 0.0133·e^{-λ|t-σ|}; eq. 31 with K∞ = 0.15 and |F| = 15 dB gives ζ∞ = 0.0133
#: (as for F_t^1, whose K schedule is the same), so 0.00133 is read as a misprint of 0.0133.
THUM2009_REMARK5 = GroupFilterDesign(
    name="thum2009-remark5",
    source="Thum et al. 2009, Remark 5, eqs. 61-64",
    subfilters=(
        SubFilterSchedule(1000.0, K0=0.5, Kinf=0.15, zeta0=0.0444, zetainf=0.0133,
                          beta=231.0, gamma=400.0, lam=105.0, sigma=0.003, phi_deg=-58.4),
    ),
)

#: The IEEJ 2022 dual-stage benchmark (our design; the benchmark has no group filter). Its RRO is
#: flat and small (0.05 nm at every one of the 210 harmonics, 3σ 2.9 % of the pitch), so a
#: sub-filter at any harmonic gains nothing measurable; the narrow-band lines that dominate its head
#: position are the fan-induced resonances at 5850 Hz (ζ 0.04, gain 15) and 6660 Hz (ζ 0.008,
#: gain 10) (reproduce ieej2022's head-position spectrum). Thum et al.'s peak filter sits at those
#: two lines, in parallel with both controllers (it adds to the PES), φ from the combined loop's
#: discrete T0 (eq. 12). The disturbance is stationary, so the design is constant in time:
#: K∞ = 0.3 and 0.2 with ζ∞ = 0.03 and 0.02, i.e. |F| = 0.5·K/ζ = 5 at both lines (eq. 31, about
#: 12.5 dB of extra attenuation with |T0| ≈ 0.64), chosen by a grid over K ∈ {0.1, 0.2, 0.3,
#: 0.45} × ζ ∈ {0.005, 0.01, 0.02, 0.03} per line for the worst case over the nine plant cases of
#: 3σ(head), seeded realizations (not the benchmark's), 0.3 s each: 14.37 → 10.04 % Tp. A larger K
#: loses on the cases whose PZT modes move T0's phase at 6660 Hz (case 9).
IEEJ2022_FANS = GroupFilterDesign(
    name="ieej2022-fans",
    source="ours: Thum et al.'s filter at the IEEJ 2022 benchmark's 5850 Hz and 6660 Hz fan lines",
    subfilters=(
        SubFilterSchedule(5850.0, K0=0.3, Kinf=0.3, zeta0=0.03, zetainf=0.03, beta=0.0, gamma=0.0, lam=0.0,
                          sigma=0.0, dip=0.0),
        SubFilterSchedule(6660.0, K0=0.2, Kinf=0.2, zeta0=0.02, zetainf=0.02, beta=0.0, gamma=0.0, lam=0.0,
                          sigma=0.0, dip=0.0),
    ),
)

GROUP_FILTERS = {d.name: d for d in (THUM2009, THUM2009_REMARK4, THUM2009_REMARK5, IEEJ2022_FANS)}
#: the group-filter design an environment uses on a drive when none is given
DEFAULT_GROUP_FILTER = {"ieej2022": "ieej2022-fans"}

# ---- Wu & Tomizuka 2007 (AFC family) and Pérez Arancibia et al. 2007 (standard AFC) -----------
# The papers print the structures (10-tap Ŝ, impulse / rectangular regressor with N1 = 1, R = rI,
# 5th-order Ŝ⁻¹, gain K_r) but no step sizes. Ours, tuned on the wu2007 scenario's tuning tracks
# (reproduce.wu2007.TUNING_SEED, disjoint from the scored ones) for Δσ(RPES) after 8 revolutions:
# FX-LMS μ = 0.3 (it diverges from μ ≈ 0.5: the loop's delay cuts its bound, section II-B; 0.4
# scores 1 point better on the tuning tracks but leaves no margin for a production unit), its
# Kalman r = 0.3; MFX-LMS μ = 0.6 (eq. 28 holds with margin on the nominal loop, min Re[Ŝ/S] ≈
# 0.79) with r = 1.0; K_r = 0.15. The Kalman filter has P(0) = 1, so K(l) = 1/(l + r), its
# measurement l being the table after revolution l. The frequency-selective scheme is tuned for
# its own index, Δσ(RTPE) (section IV): the rectangular wave (|X|² up to 4× the impulse train's)
# μ = 0.1, r = 1.0; for a fair check of Figs. 17-18 the impulse train tuned the same way has
# μ = 0.3 (``WU2007_MFXLMS_KALMAN_RTPE``). Fig. 4 leaves open whether the Kalman estimate or the
# LMS output is injected while estimating: for MFX-LMS it makes no difference (ε does not depend
# on what is injected), FX-LMS is run as in Fig. 3 with the Kalman filter estimating from its
# output (injecting the estimate puts up to a revolution of lag into the FX-LMS loop, which
# scored clearly worse on the tuning tracks). The harmonic AFC (n_max is not printed) takes the
# 16 harmonics up to 1.92 kHz, the band of the adaptive-repetitive q, and removes 5 % of each
# harmonic's error per revolution (on the perez2008 tuning heads 10 % scored alike and 24
# harmonics went unstable on a head whose resonances differ from the model).
_WU = "Wu & Tomizuka 2007"
WU2007_FXLMS = AFCDesign("wu2007-fxlms", f"{_WU}, eqs. 2-9", "fxlms", mu=0.3, mu_range=(0.005, 1.0))
WU2007_FXLMS_KALMAN = AFCDesign("wu2007-fxlms-kalman", f"{_WU}, eqs. 2-13", "fxlms", mu=0.3,
                                mu_range=(0.005, 1.0), kalman=True, kalman_r=0.3, kalman_injected=False)
WU2007_MFXLMS = AFCDesign("wu2007-mfxlms", f"{_WU}, eqs. 23-28", "mfxlms", mu=0.6, mu_range=(0.005, 1.5))
WU2007_MFXLMS_KALMAN = AFCDesign("wu2007-mfxlms-kalman", f"{_WU}, eqs. 12-13, 23-28", "mfxlms", mu=0.6,
                                 mu_range=(0.005, 1.5), kalman=True, kalman_r=1.0)
WU2007_MFXLMS_KALMAN_RTPE = AFCDesign("wu2007-mfxlms-kalman-rtpe", f"{_WU}, eqs. 12-13, 23-28, 38", "mfxlms",
                                      mu=0.3, mu_range=(0.005, 1.5), kalman=True, kalman_r=1.0)
WU2007_MFXLMS_KALMAN_RECT = AFCDesign("wu2007-mfxlms-kalman-rect", f"{_WU}, eqs. 35-38", "mfxlms", mu=0.1,
                                      mu_range=(0.005, 0.4), kalman=True, kalman_r=1.0,
                                      regressor="rectangular", rect_n1=1)
WU2007_REPETITIVE = AFCDesign("wu2007-repetitive", f"{_WU}, Figs. 8-9", "repetitive", mu=0.15,
                              mu_range=(0.01, 0.6))
PEREZ2008_AFC = AFCDesign("perez2008-afc", "Pérez Arancibia et al. 2007, eqs. 10-15", "harmonic", mu=0.05,
                          mu_range=(0.005, 1.0), harmonics=tuple(range(1, 17)))

AFC_DESIGNS = {d.name: d for d in (WU2007_FXLMS, WU2007_FXLMS_KALMAN, WU2007_MFXLMS, WU2007_MFXLMS_KALMAN,
                                   WU2007_MFXLMS_KALMAN_RTPE, WU2007_MFXLMS_KALMAN_RECT, WU2007_REPETITIVE,
                                   PEREZ2008_AFC)}

# ---- Pérez Arancibia, Lin, Tsao & Gibson 2007 (adaptive-repetitive) ----------------------------
# Printed: F_o of order 36 tuned by RLS, N = 78, N_o = 128 (LMS) and 16, 36 (inverse QR-RLS),
# γ = 4.5e-7 in their units (the largest of three in ratio 1 : 1/3 : 1/10). Not printed, ours
# (compensators.adaptive_repetitive explains γ̄): γ̄ = 1; q a 17-tap zero-phase low-pass with a
# 2 kHz cutoff (1 kHz left the RRO between 1 and 2 kHz that U1 amplifies; Fig. 9's deepest
# notches are below 960 Hz and shallower ones continue above); F_o tuned on 60 revolutions of
# PES with a robustness weighting (white noise above 3.5 kHz at 0.1·σ(PES) it must not react
# to): pure minimum variance chases the aliased 5 kHz disk-flutter line next to the aliased
# butterfly mode and leaves C - U1 unstable once the resonances are 10 % lower (bench plant
# case), the weighting keeps it stable there for ~3 % more 3σ on the tuning heads.
# LMS μ = 0.02 (normalized by N_o + 1 and the regressor power of the design record; 0.03
# scores 1 % better on the tuning heads but 0.05 diverges in the start-up transient, so 0.02
# keeps a margin), RLS 1 - λ = 1e-4 (a memory of ~1 s; 1e-5..1e-3 score alike), both chosen on
# tuning heads (reproduce.perez2008.TUNING_SEED) disjoint from the scored ones.
_PEREZ = "Pérez Arancibia et al. 2007"
PEREZ2008_CU1 = ARCDesign("perez2008-cu1", f"{_PEREZ}, Figs. 1-2 (U1 = F_o(1 + F_o G1)^-1)", "cu1",
                          gain=1.0, gain_range=(0.05, 1.0))
PEREZ2008_CU1U2 = ARCDesign("perez2008-cu1u2", f"{_PEREZ}, eqs. 1-5 (U2 = -K_o(1 - K_o G2)^-1)", "cu1u2",
                            gain=1.0, gain_range=(0.05, 1.0))
PEREZ2008_K_LMS128 = ARCDesign("perez2008-k-lms128", f"{_PEREZ}, eqs. 6-9, LMS N_o = 128", "lms",
                               gain=0.02, gain_range=(0.001, 0.1), q_order=128)
PEREZ2008_K_RLS16 = ARCDesign("perez2008-k-rls16", f"{_PEREZ}, eqs. 6-8, inverse QR-RLS N_o = 16", "rls",
                              gain=1e-4, gain_range=(1e-6, 1e-2), q_order=16)
PEREZ2008_K_RLS36 = ARCDesign("perez2008-k-rls36", f"{_PEREZ}, eqs. 6-8, inverse QR-RLS N_o = 36", "rls",
                              gain=1e-4, gain_range=(1e-6, 1e-2), q_order=36)
ARC_DESIGNS = {d.name: d for d in (PEREZ2008_CU1, PEREZ2008_CU1U2, PEREZ2008_K_LMS128, PEREZ2008_K_RLS16,
                                   PEREZ2008_K_RLS36)}

# ---- Fujimoto 2005 and Nishina & Fujimoto (repetitive PTC) -------------------------------------
# Printed: N = 2, PSG of eq. 13 with the velocity of Fig. 3; FB-RPTC without a Q filter in the
# simulations and with eqs. 16-17 (γ = 2) in the experiments; FF-RPTC stores one period in the
# simulations and the sector average in the experiments; re-learning N0 = 5, α = 0.4, Q filter
# eq. 28 with γ = 2, Nq = 10. Ours: 2 revolutions of settling under C2 before the first learning,
# and FF-RPTC's experimental average over 10 revolutions (not printed).
_FUJI, _NISH = "Fujimoto 2005", "Nishina & Fujimoto"
FUJIMOTO2005_FB = RPTCDesign("fujimoto2005-fb", f"{_FUJI}, eqs. 8-14 (simulation)", "fb", alpha=1.0)
FUJIMOTO2005_FB_Q = RPTCDesign("fujimoto2005-fb-q", f"{_FUJI}, eqs. 13, 16-17 (experiment)", "fb", alpha=1.0,
                               q_gamma=2.0, q_order=1)
FUJIMOTO2005_FF = RPTCDesign("fujimoto2005-ff", f"{_FUJI}, Fig. 4 (simulation)", "ff", n0=1, alpha=1.0)
FUJIMOTO2005_FF_AVG = RPTCDesign("fujimoto2005-ff-avg", f"{_FUJI}, section 3.2 (experiment)", "ff", n0=10,
                                 alpha=0.1)
NISHINA2009_RELEARN = RPTCDesign("nishina2009-relearn", f"{_NISH}, eqs. 14-17, 28", "relearn", n0=5, alpha=0.4,
                                 alpha_range=(1 / 6, 5 / 6), q_gamma=2.0, q_order=10)
RPTC_DESIGNS = {d.name: d for d in (FUJIMOTO2005_FB, FUJIMOTO2005_FB_Q, FUJIMOTO2005_FF, FUJIMOTO2005_FF_AVG,
                                    NISHINA2009_RELEARN)}
