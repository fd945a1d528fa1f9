"""Compensator parameters exactly as the papers print them (data only)."""

from __future__ import annotations

from .compensators.group_filter import GroupFilterDesign, SubFilterSchedule

__all__ = ["THUM2009", "THUM2009_REMARK4", "THUM2009_REMARK5", "GROUP_FILTERS"]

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
