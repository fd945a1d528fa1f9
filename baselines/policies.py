"""The papers' gain rules as policies, behind SB3's ``predict``.

Every registered compensator names its paper rules (:attr:`CompensatorSpec.rules
<hdd_rro_env.compensators.base.CompensatorSpec.rules>`): Thum et al.'s schedules and their
comparison methods (``thum-ltv``, ``thum-lti1``, ``thum-lti2``), the AFC family's and the
adaptive-repetitive stages' fixed gains (``afc-paper``, ``arc-paper``), the RPTC papers'
switching rules (``rptc-paper``, ``rptc-no-relearn``), a user's own. ``none`` switches the
compensator off where its gains can (the group filter at K = 0, an RPTC that never learns).

A policy maps an observation to the action that sets the rule's physical gains through the
environment's action map. The time since arrival (or since the last seek) is read from the
observation's ``t_since`` field, so schedules restart at every seek; the first track of a seek
episode is the one with ``seek_dist`` = 0.
"""

from __future__ import annotations

import numpy as np

from hdd_rro_env.compensators import registry

__all__ = ["ReferencePolicy", "policy_names", "make_policy", "fixed_rule_policy"]


def _core(env):
    """The batched core behind a single env, a vector env or the SB3 adapter."""
    return getattr(getattr(env, "unwrapped", env), "core", None) or env.core


class ReferencePolicy:
    """The rule ``name`` of the env's compensator (or the given ``rule``, a
    :data:`~hdd_rro_env.compensators.base.Rule`) as an SB3-like ``predict(obs, state=None,
    episode_start=None, deterministic=True)``. ValueError when the compensator has no such rule."""

    def __init__(self, env, name: str, rule=None) -> None:
        core = _core(env)
        comp = core.compensator
        self.core, self.name = core, name
        self.gain_map = core.gain_map
        if rule is not None:  # a rule of the compensator's fixed-rule family (fixed_rule_policy)
            self.rule = rule
        elif name == "none":
            if comp.off_gains is None:
                raise ValueError(f"policy 'none' needs a compensator whose gains can switch it off; "
                                 f"compensator={comp.name!r} has none (run the group filter at K = 0 instead)")
            off = np.asarray(comp.off_gains, dtype=np.float64)
            self.rule = lambda t, first, dt: np.tile(off, (len(t), 1))
        elif name in comp.rules:
            self.rule = comp.rules[name]
        else:
            own = (["none"] if comp.off_gains is not None else []) + list(comp.rules)
            where = [s.name for s in registry.specs() if name in s.rules]
            raise ValueError(f"policy {name!r} is not a rule of compensator={comp.name!r} (its policies: "
                             f"{', '.join(own)}); {name!r} is a rule of: {', '.join(where) or 'no compensator'}")
        self.t_index = core.obs_names.index("t_since")
        self.seek_index = core.obs_names.index("seek_dist") if "seek_dist" in core.obs_names else None
        self.period_s = core.reset_period_s
        self.dt = core.n_interval * core.drive.Ts

    def gains(self, t_s: np.ndarray, first: np.ndarray | None = None) -> np.ndarray:
        """Physical gains (len(t_s), n) for intervals starting at ``t_s`` (s) since arrival/seek."""
        t_s = np.asarray(t_s, dtype=np.float64)
        first = np.ones(len(t_s), dtype=bool) if first is None else np.asarray(first, dtype=bool)
        return self.rule(t_s, first, self.dt)

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        obs = np.asarray(obs, dtype=np.float64)
        single = obs.ndim == 1
        o = obs[None] if single else obs
        # t_since is measured at the start of the interval the action will act on
        t = o[:, self.t_index] * self.period_s
        first = (o[:, self.seek_index] == 0) if self.seek_index is not None else None
        a = self.core.compensator.action_for(self.gains(t, first), t + 0.5 * self.dt, first).astype(np.float32)
        return (a[0] if single else a), state


def fixed_rule_policy(env, params) -> ReferencePolicy:
    """The fixed rule of parameters ``params`` (one row, or one row per member) from the family
    of ``env``'s compensator (:meth:`~hdd_rro_env.compensators.base.Compensator.fixed_rule`)."""
    return ReferencePolicy(env, "fixed rule", rule=_core(env).compensator.fixed_rule(params))


def policy_names() -> list[str]:
    """Every rule some registered compensator offers, ``none`` first."""
    return registry.rule_names()


def make_policy(name: str, env) -> ReferencePolicy:
    """A reference policy by its name (:func:`policy_names`) for ``env``'s compensator."""
    if name not in policy_names():
        raise ValueError(f"unknown policy {name!r}; policies: {', '.join(policy_names())}")
    return ReferencePolicy(env, name)
