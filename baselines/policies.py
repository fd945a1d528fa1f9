"""The papers' gain rules as policies: Thum et al.'s schedules and their comparison methods, the
AFC family's fixed gains (Wu & Tomizuka, Pérez Arancibia et al.) and the adaptive-repetitive
stages' fixed gains (Pérez Arancibia et al.).

Each policy maps an observation to the action that sets the paper's physical gains, through the
environment's :class:`~hdd_rro_env.envs.core.GainMap`. The time since arrival (or since the last
seek) is read from the observation's ``t_since`` field, so Thum's schedule restarts at every seek.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from hdd_rro_env.compensators.rptc import paper_learning_gain

__all__ = ["ReferencePolicy", "NoCompensation", "ThumLTV", "ThumLTI", "AFCPaper", "ARCPaper", "RPTCPaper",
           "POLICIES", "make_policy"]


class ReferencePolicy(ABC):
    """SB3-like ``predict(obs, state=None, episode_start=None, deterministic=True)``; a concrete
    policy says which physical gains (K, ζ) it wants at time ``t_s`` since arrival/seek."""

    name = "reference"

    def __init__(self, env) -> None:
        core = getattr(getattr(env, "unwrapped", env), "core", None) or env.core
        self.core = core
        self.gain_map = core.gain_map
        self.t_index = core.obs_names.index("t_since")
        self.period_s = core.reset_period_s
        self.design = core.design

    @abstractmethod
    def gains(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(K, ζ) of shape (len(t_s), n) for the intervals starting at ``t_s`` (s)."""

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        obs = np.asarray(obs, dtype=np.float64)
        single = obs.ndim == 1
        o = obs[None] if single else obs
        # t_since is measured at the start of the interval the action will act on
        t = o[:, self.t_index] * self.period_s
        K, Z = self.gains(t)
        a = self.gain_map.action(K, Z).astype(np.float32)
        return (a[0] if single else a), state


class NoCompensation(ReferencePolicy):
    """The main loop alone: every K_i = 0."""

    name = "none"

    def gains(self, t_s):
        n = self.gain_map.n
        return np.zeros((len(t_s), n)), np.full((len(t_s), n), self.gain_map.zeta_lo)


class ThumLTV(ReferencePolicy):
    """Thum et al. eqs. 33-34 with the paper's parameters (eqs. 47-54), evaluated at the middle
    of each decision interval and restarted at each arrival or seek."""

    name = "thum-ltv"

    def gains(self, t_s):
        dt = self.core.n_interval * self.core.drive.Ts
        return self.design.gains_at(t_s + 0.5 * dt)


class ThumLTI(ReferencePolicy):
    """F_LTI1 (``t0 = 0``, Thum eq. 55) or F_LTI2 (``t0 = ∞``, eq. 56): the schedule frozen."""

    def __init__(self, env, t0: float) -> None:
        super().__init__(env)
        self.t0 = t0
        self.name = "thum-lti1" if t0 == 0.0 else "thum-lti2"

    def gains(self, t_s):
        K, Z = self.design.gains_at(np.full(len(t_s), self.t0))
        return K, Z


class AFCPaper(ReferencePolicy):
    """An AFC-family compensator at its design's gains (``hdd_rro_env.designs``): the step size μ
    (or K_r) fixed, the Kalman R = r·I fixed so its gain K(l) = P/(P + r) decreases over the
    revolutions (Wu & Tomizuka eq. 13: the paper's time-varying gain)."""

    name = "afc-paper"

    def __init__(self, env) -> None:
        super().__init__(env)
        if self.core.afc is None:
            raise ValueError("afc-paper needs an environment with an AFC compensator "
                             "(compensator='afc-mfxlms-kalman', ...)")

    def gains(self, t_s):
        return np.tile(self.core.nominal_gains, (len(t_s), 1)), np.zeros((len(t_s), 0))


class ARCPaper(AFCPaper):
    """An adaptive-repetitive stage at its design's gain: U1 and K_o at full strength, the LMS
    step μ or the RLS forgetting 1 - λ of the adaptive Q fixed (Pérez Arancibia et al. Table I);
    with an AFC on top, its step size fixed."""

    name = "arc-paper"

    def __init__(self, env) -> None:
        ReferencePolicy.__init__(self, env)
        if self.core.arc is None:
            raise ValueError("arc-paper needs an environment with an adaptive-repetitive compensator "
                             "(compensator='arc-lms128', ...)")


class RPTCPaper(ReferencePolicy):
    """The RPTC papers' switching rules (:func:`~hdd_rro_env.compensators.rptc.paper_learning_gain`):
    FB-RPTC learns every revolution after settling; FF-RPTC stores the period once after settling;
    with re-learning, the first track's N0-average and then one revolution at α after each seek
    (Nishina & Fujimoto eq. 16). ``relearn=False``: the same without re-learning (the paper's
    comparison: the first track's signal is kept for every later track). The revolution since
    arrival comes from ``t_since``, the first track from ``seek_dist`` = 0."""

    def __init__(self, env, relearn: bool = True) -> None:
        super().__init__(env)
        if self.core.rptc is None:
            raise ValueError("rptc-paper needs an environment with an RPTC compensator (compensator='rptc-ff', ...)")
        self.relearn = relearn
        self.name = "rptc-paper" if relearn else "rptc-no-relearn"
        self.seek_index = self.core.obs_names.index("seek_dist") if "seek_dist" in self.core.obs_names else None
        self.rev_s = 1.0 / self.core.drive.spec.spindle_hz

    def gains(self, t_s, first=None):
        d = self.core.rptc_design
        first = np.ones(len(t_s), dtype=bool) if first is None else first
        g = np.array([paper_learning_gain(d, int(np.floor(t / self.rev_s + 1e-6)), bool(f))
                      if (f or self.relearn) else 0.0 for t, f in zip(t_s, first)])
        G = np.stack([(g > 0).astype(np.float64), np.where(g > 0, g, d.alpha)], -1)
        return G, np.zeros((len(t_s), 0))

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        obs = np.asarray(obs, dtype=np.float64)
        single = obs.ndim == 1
        o = obs[None] if single else obs
        t = o[:, self.t_index] * self.period_s
        first = (o[:, self.seek_index] == 0) if self.seek_index is not None else None
        G, Z = self.gains(t, first)
        a = self.gain_map.action(G, Z).astype(np.float32)
        return (a[0] if single else a), state


POLICIES = {
    "none": NoCompensation,
    "thum-ltv": ThumLTV,
    "thum-lti1": lambda env: ThumLTI(env, 0.0),
    "thum-lti2": lambda env: ThumLTI(env, 1.0),
    "afc-paper": AFCPaper,
    "arc-paper": ARCPaper,
    "rptc-paper": RPTCPaper,
    "rptc-no-relearn": lambda env: RPTCPaper(env, relearn=False),
}


def make_policy(name: str, env) -> ReferencePolicy:
    """A reference policy by its CLI name (``none``, ``thum-ltv``, ``thum-lti1``, ``thum-lti2``,
    ``afc-paper``, ``arc-paper``, ``rptc-paper``, ``rptc-no-relearn``)."""
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; policies: {', '.join(POLICIES)}")
    return POLICIES[name](env)
