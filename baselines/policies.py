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

__all__ = ["ReferencePolicy", "NoCompensation", "ThumLTV", "ThumLTI", "AFCPaper", "ARCPaper", "POLICIES",
           "make_policy"]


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


POLICIES = {
    "none": NoCompensation,
    "thum-ltv": ThumLTV,
    "thum-lti1": lambda env: ThumLTI(env, 0.0),
    "thum-lti2": lambda env: ThumLTI(env, 1.0),
    "afc-paper": AFCPaper,
    "arc-paper": ARCPaper,
}


def make_policy(name: str, env) -> ReferencePolicy:
    """A reference policy by its CLI name (``none``, ``thum-ltv``, ``thum-lti1``, ``thum-lti2``,
    ``afc-paper``, ``arc-paper``)."""
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; policies: {', '.join(POLICIES)}")
    return POLICIES[name](env)
