"""An agent's whole decision path as plain float32 arrays: what ``hdd-rro export`` writes out.

One decision maps an observation (and, for an agent acting relative to a rule, the rule's gains at
that decision; for a recurrent agent, its LSTM state) to the physical gains the compensator
applies, in four stages:

1. the observation normalization of training (VecNormalize's clipped z-score);
2. the policy network's deterministic action: RecurrentPPO's LSTM (PyTorch's gate order i, f, g,
   o) where there is one, then the actor's dense layers (SB3's MLP policy of PPO, or the actor of
   SAC/TD3 with its tanh squash);
3. the action clipped to [-1, 1] (SB3's ``predict`` clips or unscales to the action box);
4. the compensator's gain laws (:class:`hdd_rro_env.compensators.base.GainLaw`): the action map
   to physical gains, with the clipping and residual scaling of the env's ``decide``;
5. for an agent trained with the env's guard (``guard_ratio``, ``guard_around``), the gains
   projected into the certified box (:class:`GuardBox`), as the env's guard does.

:meth:`DecisionPath.run` computes it in float32, the network by
:func:`~hdd_rro_env.agents.network.forward_rows` (the loaded agents' pass, in the C export's order
of operations); :meth:`DecisionPath.cost` counts its operations and bytes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hdd_rro_env.compensators.base import GainLaw

from .network import ACTIVATIONS, Dense, LSTMLayer, forward_rows, network_layers  # noqa: F401  (the path's API)

__all__ = ["Dense", "LSTMLayer", "DecisionPath", "DecisionCost", "GuardBox", "decision_path"]


@dataclass(frozen=True)
class GuardBox:
    """The env's guard as an exported path applies it, after the gain laws: ``around="steady"``
    clips each gain into [lo, hi] (the box ĝ·ratio^[-1, 1] around the rule's steady gains);
    ``around="schedule"`` into [c/ratio, c·ratio], c the rule's gains at the decision as its
    own policy sets them (the last n floats of the path's ``ref`` input). ``ratio``: one for
    every gain, or a tuple of one per gain."""

    around: str
    ratio: float | tuple[float, ...]
    lo: tuple[float, ...] = ()
    hi: tuple[float, ...] = ()

@dataclass(frozen=True)
class DecisionCost:
    """The work of one decision: multiply-adds, other arithmetic operations (adds of biases,
    clips, scalings), transcendental evaluations (tanh, exp, pow, log), the weights' bytes
    (float32) and the state carried between decisions (bytes)."""

    macs: int
    other_ops: int
    transcendentals: int
    weight_bytes: int
    state_bytes: int

    @property
    def flops(self) -> int:
        """Floating-point operations, a multiply-add counted as two and a transcendental as one."""
        return 2 * self.macs + self.other_ops + self.transcendentals


@dataclass(frozen=True)
class DecisionPath:
    """An agent's decision path (module docstring). ``obs_mean``/``obs_std`` and ``clip_obs``:
    the normalization (None: none); ``lstm``: RecurrentPPO's actor LSTM or None; ``layers``: the
    actor's dense layers to the action; ``squash``: a tanh on the last layer's output (SAC);
    ``laws``: one per gain, ``gain_names`` their names; ``meta``: what the agent was trained on
    (env id, compensator, action mode, scenario, drive) and the decision interval (s) and
    spindle frequency (Hz) of its env; ``guard``: the env's guard it was trained with, or None."""

    name: str
    obs_dim: int
    obs_mean: np.ndarray | None
    obs_std: np.ndarray | None
    clip_obs: float
    lstm: LSTMLayer | None
    layers: tuple[Dense, ...]
    squash: bool
    laws: tuple[GainLaw, ...]
    gain_names: tuple[str, ...]
    meta: dict = field(default_factory=dict)
    guard: GuardBox | None = None

    @property
    def relative(self) -> bool:
        """Whether a decision reads the rule's gains (``ref``: residual action mode, or a guard
        that follows the rule's schedule)."""
        return self.ref_dim > 0

    @property
    def ref_dim(self) -> int:
        """Floats of ``ref``: the rule's gains the laws act around (residual mode), then the
        guard's centre where it follows the schedule (the rule's gains as its own policy sets
        them for the decision, the box's centre ``hdd-rro certify --schedule-ratio`` certifies)."""
        laws = self.n_gains if any(law.relative for law in self.laws) else 0
        return laws + (self.n_gains if self.guard is not None and self.guard.around == "schedule" else 0)

    @property
    def n_gains(self) -> int:
        return len(self.laws)

    @property
    def state_dim(self) -> int:
        """Floats carried from one decision to the next (h and c of the LSTM; 0 without one)."""
        return 0 if self.lstm is None else 2 * self.lstm.hidden

    def zero_state(self) -> np.ndarray:
        """The state at an episode's start (an LSTM starts from h = c = 0)."""
        return np.zeros(self.state_dim, dtype=np.float32)

    def action(self, obs: np.ndarray, state: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The deterministic action in [-1, 1] (float32) for one observation, and the next state."""
        x = np.asarray(obs, dtype=np.float32)
        if self.obs_mean is not None:
            x = np.clip((x - self.obs_mean) / self.obs_std, -self.clip_obs, self.clip_obs).astype(np.float32)
        new_state = self.zero_state()
        h = c = None
        if self.lstm is not None:  # the network pass is the loaded agent's (network.forward_rows)
            H = self.lstm.hidden
            s = self.zero_state() if state is None else np.asarray(state, dtype=np.float32)
            h, c = s[None, :H], s[None, H:]
        y, h, c = forward_rows(self.lstm, self.layers, self.squash, x[None], h, c)
        if self.lstm is not None:
            new_state = np.concatenate([h[0], c[0]]).astype(np.float32)
        x = y[0]
        return np.clip(x, -1.0, 1.0).astype(np.float32), new_state

    def gains(self, action: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
        """The physical gains for ``action`` (float32 arithmetic, as the exports)."""
        a = np.asarray(action, dtype=np.float32)
        n = self.n_gains
        r = np.zeros(self.ref_dim or n, np.float32) if ref is None else np.asarray(ref, dtype=np.float32)
        g = np.array([_law32(law, a[i], r[i]) for i, law in enumerate(self.laws)], dtype=np.float32)
        b = self.guard
        if b is None:
            return g
        if b.around == "schedule":
            c = r[self.ref_dim - n:]
            r = np.asarray(b.ratio, dtype=np.float32)
            lo, hi = c / r, c * r
        else:
            lo, hi = np.asarray(b.lo, np.float32), np.asarray(b.hi, np.float32)
        return np.minimum(np.maximum(g, lo), hi).astype(np.float32)

    def run(self, obs, ref=None, state=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One decision: the gains, the action (float32) and the next state."""
        if self.relative and ref is None:
            raise ValueError(f"{self.name}: acts relative to a rule; give its gains (ref) at this decision")
        a, s = self.action(obs, state)
        return self.gains(a, ref), a, s

    def cost(self) -> DecisionCost:
        """Operations and bytes of one decision (:class:`DecisionCost`)."""
        macs = other = trans = weights = 0
        if self.obs_mean is not None:
            other += 3 * self.obs_dim  # subtract, divide, clip
            weights += 8 * self.obs_dim
        if self.lstm is not None:
            L, H = self.lstm, self.lstm.hidden
            macs += L.w_ih.size + L.w_hh.size
            other += 2 * 4 * H + 3 * H  # two bias adds per gate row; c' and h' products and sum
            trans += 5 * H  # three sigmoids, two tanh
            weights += 4 * (L.w_ih.size + L.w_hh.size + L.b_ih.size + L.b_hh.size)
        for layer in self.layers:
            macs += layer.weight.size
            other += layer.bias.size + (layer.bias.size if layer.activation == "relu" else 0)
            trans += layer.bias.size if layer.activation == "tanh" else 0
            weights += 4 * (layer.weight.size + layer.bias.size)
        n = self.n_gains
        trans += n if self.squash else 0
        other += n  # the action clip
        for law in self.laws:
            other += {"linear": 3, "log": 3, "switch": 1, "scale": 4, "toggle": 3}[law.kind]
            trans += 1 if law.kind in ("log", "scale") else 0
        weights += 4 * 5 * n  # each law's constants
        if self.guard is not None:  # two comparisons a gain; the box's bounds (two products, or constants)
            other += 2 * n + (2 * n if self.guard.around == "schedule" else 0)
            weights += 4 * (np.size(self.guard.ratio) if self.guard.around == "schedule" else 2 * n)
        return DecisionCost(macs, other, trans, weights, 4 * self.state_dim)


def _law32(law: GainLaw, a: np.float32, r: np.float32) -> np.float32:
    """:meth:`GainLaw.apply` in float32, as the exports compute it."""
    f = np.float32
    a = np.clip(a, f(-1), f(1))
    u = (a + f(1)) * f(0.5)
    lo, hi = f(law.lo), f(law.hi)
    if law.kind == "linear":
        return lo + (hi - lo) * u
    if law.kind == "log":
        return lo * np.exp(u * f(math.log(law.hi / law.lo)))
    if law.kind == "switch":
        return f(1) if a > 0 else f(0)
    if law.kind == "scale":
        e = np.clip(f(law.base) + a, f(-1), f(1))
        return np.clip(r * np.exp(e * f(math.log(law.ratio))), lo, hi)
    return f(1) if (a > f(-0.5) if r > f(0.5) else a > f(0.5)) else f(0)


def decision_path(model: str | Path) -> DecisionPath:
    """The decision path of the agent ``model`` (a shipped name, an agent folder or its model.zip),
    read without executing anything from its files (:func:`hdd_rro_env.agents.load.load_agent`),
    with the gain laws of its compensator in the env it was trained for."""
    from hdd_rro_env.harnesses.trained_episodes import trained_env

    from .load import load_agent

    factory = load_agent(model)
    env_id, kwargs = trained_env(factory)
    from hdd_rro_env.harnesses.evaluation import make_eval_env

    ep = make_eval_env(env_id, 1, **kwargs)
    learned = factory(ep)
    lstm, layers, squash = network_layers(learned.policy)
    space = learned.policy.action_space
    if not (np.all(space.low == -1) and np.all(space.high == 1)):
        raise ValueError(f"{model}: the action box is not [-1, 1] (got {space})")
    n = learned.normalization
    core = ep.core
    laws = core.compensator.gain_laws()
    meta = {"env_id": env_id, "compensator": factory.compensator, "action_mode": kwargs.get("action_mode", "absolute"),
            "scenario": factory.scenario, "drive": core.drive.spec.name, "decision_s": core.n_interval * core.drive.Ts,
            "spindle_hz": core.drive.spec.spindle_hz, "algo": factory.files.meta["algo"]}
    return DecisionPath(
        guard=_guard_box(model, core),
        name=str(model), obs_dim=int(ep.single_observation_space.shape[0]),
        obs_mean=None if n is None else np.asarray(n["obs_mean"], dtype=np.float32),
        obs_std=None if n is None else np.sqrt(np.asarray(n["obs_var"]) + n["epsilon"]).astype(np.float32),
        clip_obs=float(n["clip_obs"]) if n is not None else math.inf,
        lstm=lstm, layers=tuple(layers), squash=squash, laws=tuple(laws), gain_names=tuple(core.gain_names),
        meta=meta)


def _guard_box(model, core) -> GuardBox | None:
    """The guard of ``core``'s config as :class:`GuardBox` (None without one). A rate limit
    (``guard_step``) needs the gains in force, which the exports do not carry: refused."""
    c = core.cfg
    if c.guard_ratio is None:
        return None
    if c.guard_step is not None:
        raise ValueError(f"{model}: trained with guard_step={c.guard_step:g}; the exports apply the guard's box "
                         "but not its rate limit (it needs the gains in force): export an agent trained without it")
    if c.guard_around == "steady":
        lo, hi = core.guard_box
        return GuardBox("steady", _ratio(c.guard_ratio), tuple(map(float, lo)), tuple(map(float, hi)))
    return GuardBox("schedule", _ratio(c.guard_ratio))


def _ratio(r) -> float | tuple[float, ...]:
    return tuple(map(float, r)) if isinstance(r, (tuple, list)) else float(r)
