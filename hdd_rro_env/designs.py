"""Compensator parameters exactly as the papers print them (data only)."""

from __future__ import annotations

from .compensators.afc import AFCDesign
from .compensators.group_filter import GroupFilterDesign, SubFilterSchedule

__all__ = ["THUM2009", "THUM2009_REMARK4", "THUM2009_REMARK5", "GROUP_FILTERS", "AFC_DESIGNS", "ENV_COMPENSATORS"]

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

GROUP_FILTERS = {d.name: d for d in (THUM2009, THUM2009_REMARK4, THUM2009_REMARK5)}

# ---- Wu & Tomizuka 2007 (AFC family) and Pérez Arancibia et al. 2007 (standard AFC) -----------
# The papers print the structures (10-tap Ŝ, impulse / rectangular regressor with N1 = 1, R = rI,
# 5th-order Ŝ⁻¹, gain K_r) but no step sizes. Ours, tuned on the wu2007 scenario's tuning tracks
# (reproduce.wu2007.TUNING_SEED, disjoint from the scored ones) for Δσ(RPES) after 8 revolutions:
# FX-LMS μ = 0.3 (it diverges from μ ≈ 0.5: the loop's delay cuts its bound, section II-B; 0.4
# scores 2 points better on the tuning tracks but leaves no margin for a production unit);
# MFX-LMS μ = 0.6 (eq. 28 holds with margin on the nominal loop, min Re[Ŝ/S] ≈ 0.79); the
# rectangular regressor (|X|² up to 4× the impulse train's) μ = 0.15; Kalman R = r·I with r = 0.3
# against P(0) = 1, so K(l) = 1/(l + 0.3); K_r = 0.15. Fig. 4 leaves open whether the Kalman
# estimate or the LMS output is injected while estimating: for MFX-LMS it makes no difference
# (ε does not depend on what is injected), FX-LMS is run as in Fig. 3 with the Kalman filter
# estimating from its output (injecting the estimate puts up to a revolution of lag into the
# FX-LMS loop, which scored clearly worse on the tuning tracks). The harmonic AFC removes 20 % of
# each harmonic's error per revolution.
_WU = "Wu & Tomizuka 2007"
WU2007_FXLMS = AFCDesign("wu2007-fxlms", f"{_WU}, eqs. 2-9", "fxlms", mu=0.3, mu_range=(0.005, 1.0))
WU2007_FXLMS_KALMAN = AFCDesign("wu2007-fxlms-kalman", f"{_WU}, eqs. 2-13", "fxlms", mu=0.3,
                                mu_range=(0.005, 1.0), kalman=True, kalman_r=0.3, kalman_injected=False)
WU2007_MFXLMS = AFCDesign("wu2007-mfxlms", f"{_WU}, eqs. 23-28", "mfxlms", mu=0.6, mu_range=(0.005, 1.5))
WU2007_MFXLMS_KALMAN = AFCDesign("wu2007-mfxlms-kalman", f"{_WU}, eqs. 12-13, 23-28", "mfxlms", mu=0.6,
                                 mu_range=(0.005, 1.5), kalman=True, kalman_r=0.3)
WU2007_MFXLMS_KALMAN_RECT = AFCDesign("wu2007-mfxlms-kalman-rect", f"{_WU}, eqs. 35-37", "mfxlms", mu=0.15,
                                      mu_range=(0.005, 0.4), kalman=True, kalman_r=0.3,
                                      regressor="rectangular", rect_n1=1)
WU2007_REPETITIVE = AFCDesign("wu2007-repetitive", f"{_WU}, Figs. 8-9", "repetitive", mu=0.15,
                              mu_range=(0.01, 0.6))
PEREZ2008_AFC = AFCDesign("perez2008-afc", "Pérez Arancibia et al. 2007, eqs. 10-15", "harmonic", mu=0.2,
                          mu_range=(0.005, 1.0), harmonics=tuple(range(1, 11)))

AFC_DESIGNS = {d.name: d for d in (WU2007_FXLMS, WU2007_FXLMS_KALMAN, WU2007_MFXLMS, WU2007_MFXLMS_KALMAN,
                                   WU2007_MFXLMS_KALMAN_RECT, WU2007_REPETITIVE, PEREZ2008_AFC)}

#: the environments' ``compensator=`` names of the AFC family ("group-filter" is Thum's)
ENV_COMPENSATORS = {
    "afc-fxlms": WU2007_FXLMS, "afc-fxlms-kalman": WU2007_FXLMS_KALMAN,
    "afc-mfxlms": WU2007_MFXLMS, "afc-mfxlms-kalman": WU2007_MFXLMS_KALMAN,
    "afc-mfxlms-kalman-rect": WU2007_MFXLMS_KALMAN_RECT, "repetitive": WU2007_REPETITIVE,
    "afc-harmonic": PEREZ2008_AFC,
}
