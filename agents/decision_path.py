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
   to physical gains, with the clipping and residual scaling of the env's ``decide``.

:meth:`DecisionPath.run` computes it in float32 with numpy, the arithmetic the ONNX and C exports
do; :meth:`DecisionPath.cost` counts its operations and bytes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit

from hdd_rro_env.compensators.base import GainLaw

__all__ = ["Dense", "LSTMLayer", "DecisionPath", "DecisionCost", "decision_path", "forward_rows"]

ACTIVATIONS = ("none", "tanh", "relu")


@dataclass(frozen=True)
class Dense:
    """y = act(W x + b): ``weight`` (out, in) and ``bias`` (out,), float32; ``activation`` one
    of :data:`ACTIVATIONS`."""

    weight: np.ndarray
    bias: np.ndarray
    activation: str = "none"

    def __post_init__(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"Dense.activation must be one of {list(ACTIVATIONS)}, got {self.activation!r}")
        if self.weight.ndim != 2 or self.bias.shape != (self.weight.shape[0],):
            raise ValueError(f"Dense needs weight (out, in) and bias (out,), got {self.weight.shape}, "
                             f"{self.bias.shape}")


@dataclass(frozen=True)
class LSTMLayer:
    """One LSTM layer in PyTorch's form: gates [i, f, g, o] = W_ih x + b_ih + W_hh h + b_hh
    (each of ``hidden`` rows); c' = σ(f)·c + σ(i)·tanh(g), h' = σ(o)·tanh(c')."""

    w_ih: np.ndarray
    w_hh: np.ndarray
    b_ih: np.ndarray
    b_hh: np.ndarray

    @property
    def hidden(self) -> int:
        return self.w_hh.shape[1]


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
    spindle frequency (Hz) of its env."""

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

    @property
    def relative(self) -> bool:
        """Whether a decision reads the rule's gains (residual action mode)."""
        return any(law.relative for law in self.laws)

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
        if self.lstm is not None:
            L, H = self.lstm, self.lstm.hidden
            s = self.zero_state() if state is None else np.asarray(state, dtype=np.float32)
            h, c = s[:H], s[H:]
            z = L.w_ih @ x + L.b_ih + L.w_hh @ h + L.b_hh
            sig = lambda v: (1.0 / (1.0 + np.exp(-v))).astype(np.float32)  # noqa: E731
            c = sig(z[H:2 * H]) * c + sig(z[:H]) * np.tanh(z[2 * H:3 * H])
            h = sig(z[3 * H:]) * np.tanh(c)
            x = h.astype(np.float32)
            new_state = np.concatenate([h, c]).astype(np.float32)
        for layer in self.layers:
            x = layer.weight @ x + layer.bias
            x = np.tanh(x) if layer.activation == "tanh" else np.maximum(x, 0) if layer.activation == "relu" else x
        if self.squash:
            x = np.tanh(x)
        return np.clip(x, -1.0, 1.0).astype(np.float32), new_state

    def gains(self, action: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
        """The physical gains for ``action`` (float32 arithmetic, as the exports)."""
        a = np.asarray(action, dtype=np.float32)
        r = np.zeros(self.n_gains, np.float32) if ref is None else np.asarray(ref, dtype=np.float32)
        return np.array([_law32(law, a[i], r[i]) for i, law in enumerate(self.laws)], dtype=np.float32)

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


@njit(cache=True)
def _dense_rows(x, W, b, act):  # pragma: no cover  (compiled)
    """act(W x + b) for each row of ``x`` (B, in) on its own, in the C export's order: the dot
    product accumulated in float32 from i = 0, then the bias."""
    B, n_in = x.shape
    n_out = W.shape[0]
    y = np.empty((B, n_out), np.float32)
    for r in range(B):
        for o in range(n_out):
            s = np.float32(0.0)
            for i in range(n_in):
                s += W[o, i] * x[r, i]
            s += b[o]
            if act == 1:
                s = np.tanh(s)
            elif act == 2 and s < 0:
                s = np.float32(0.0)
            y[r, o] = s
    return y


@njit(cache=True)
def _lstm_rows(x, h, c, w_ih, w_hh, b_ih, b_hh):  # pragma: no cover  (compiled)
    """One LSTM step for each row on its own (gates i, f, g, o; the C export's order)."""
    B, n_in = x.shape
    H = h.shape[1]
    h2, c2 = np.empty_like(h), np.empty_like(c)
    z = np.empty(4 * H, np.float32)
    one = np.float32(1.0)
    for r in range(B):
        for q in range(4 * H):
            s = np.float32(0.0)
            t = np.float32(0.0)
            for i in range(n_in):
                s += w_ih[q, i] * x[r, i]
            for i in range(H):
                t += w_hh[q, i] * h[r, i]
            z[q] = s + b_ih[q] + t + b_hh[q]
        for j in range(H):
            cj = one / (one + np.exp(-z[H + j])) * c[r, j] + one / (one + np.exp(-z[j])) * np.tanh(z[2 * H + j])
            c2[r, j] = cj
            h2[r, j] = one / (one + np.exp(-z[3 * H + j])) * np.tanh(cj)
    return h2, c2


@njit(cache=True)
def _tanh_rows(x):  # pragma: no cover  (compiled)
    """tanh of every entry, one at a time (the same function for every position of a batch)."""
    y = np.empty_like(x)
    for r in range(x.shape[0]):
        for o in range(x.shape[1]):
            y[r, o] = np.tanh(x[r, o])
    return y


_ACT_CODE = {"none": 0, "tanh": 1, "relu": 2}


def forward_rows(lstm: LSTMLayer | None, layers, squash: bool, x: np.ndarray, h: np.ndarray | None = None,
                 c: np.ndarray | None = None):
    """The network's output for the normalized observation rows ``x`` (B, obs_dim), float32, and
    for an LSTM the next (h, c) (B, hidden) from (h, c): every row computed on its own, in a fixed
    order (the C export's), so that no row depends on the others or on the batch size, in float32
    throughout. Returns (y, h, c) (h, c None without an LSTM)."""
    x = np.ascontiguousarray(x, dtype=np.float32)
    if lstm is not None:
        h, c = _lstm_rows(x, np.ascontiguousarray(h, dtype=np.float32), np.ascontiguousarray(c, dtype=np.float32),
                          lstm.w_ih, lstm.w_hh, lstm.b_ih, lstm.b_hh)
        x = h
    for layer in layers:
        x = _dense_rows(x, layer.weight, layer.bias, _ACT_CODE[layer.activation])
    return (_tanh_rows(x) if squash else x), h, c


def _f32(t) -> np.ndarray:
    return np.ascontiguousarray(t.detach().cpu().numpy(), dtype=np.float32)


def _dense_layers(seq) -> list[Dense]:
    """The Linear/Tanh/ReLU sequence ``seq`` (a torch Sequential or a list of modules) as Dense layers."""
    import torch.nn as nn

    out: list[Dense] = []
    for m in seq:
        if isinstance(m, nn.Linear):
            out.append(Dense(_f32(m.weight), _f32(m.bias)))
        elif isinstance(m, (nn.Tanh, nn.ReLU)) and out and out[-1].activation == "none":
            out[-1] = Dense(out[-1].weight, out[-1].bias, "tanh" if isinstance(m, nn.Tanh) else "relu")
        elif not isinstance(m, (nn.Identity, nn.Flatten)):
            raise ValueError(f"cannot export a policy layer {type(m).__name__} (Linear, Tanh and ReLU are exported)")
    return out


def network_layers(policy) -> tuple[LSTMLayer | None, list[Dense], bool]:
    """The actor of an SB3 policy (PPO's and RecurrentPPO's ActorCriticPolicy, SAC's and TD3's
    actor) as (LSTM or None, dense layers to the action, tanh squash)."""
    import torch.nn as nn

    if hasattr(policy, "actor") and hasattr(policy.actor, "mu"):  # SAC, TD3
        actor = policy.actor
        if isinstance(actor.mu, nn.Sequential):  # TD3: mu ends in its own Tanh
            return None, _dense_layers(actor.mu), False
        return None, _dense_layers([*actor.latent_pi, actor.mu]), True
    lstm = None
    if hasattr(policy, "lstm_actor"):
        L = policy.lstm_actor
        if L.num_layers != 1 or L.bidirectional or getattr(L, "proj_size", 0):
            raise ValueError("only a one-layer, one-directional LSTM without projection is exported")
        lstm = LSTMLayer(_f32(L.weight_ih_l0), _f32(L.weight_hh_l0), _f32(L.bias_ih_l0), _f32(L.bias_hh_l0))
    # with gSDE too, the deterministic action is the mean: action_net of the latent
    return lstm, _dense_layers([*policy.mlp_extractor.policy_net, policy.action_net]), False


def decision_path(model: str | Path) -> DecisionPath:
    """The decision path of the agent ``model`` (a shipped name, an agent folder or its model.zip),
    read without executing anything from its files (:func:`hdd_rro_env.agents.load.load_agent`),
    with the gain laws of its compensator in the env it was trained for."""
    from hdd_rro_env.trained_episodes import trained_env

    from .load import load_agent

    factory = load_agent(model)
    env_id, kwargs = trained_env(factory)
    from hdd_rro_env.evaluation import make_eval_env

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
        name=str(model), obs_dim=int(ep.single_observation_space.shape[0]),
        obs_mean=None if n is None else np.asarray(n["obs_mean"], dtype=np.float32),
        obs_std=None if n is None else np.sqrt(np.asarray(n["obs_var"]) + n["epsilon"]).astype(np.float32),
        clip_obs=float(n["clip_obs"]) if n is not None else math.inf,
        lstm=lstm, layers=tuple(layers), squash=squash, laws=tuple(laws), gain_names=tuple(core.gain_names),
        meta=meta)
