"""A policy network as plain float32 arrays, and its forward pass.

The actor of an SB3 policy (PPO's MLP, SAC's and TD3's actor, RecurrentPPO's LSTM and MLP) is
read into :class:`Dense` and :class:`LSTMLayer` records (:func:`network_layers`);
:func:`forward_rows` runs them on a batch, every row on its own in a fixed order of float32
operations (the C export's), so that no row's output depends on the others or on the batch size.
Loaded agents act through it (:class:`hdd_rro_env.agents.load.LearnedPolicy`) and the exported
decision path holds the same records (:mod:`hdd_rro_env.agents.decision_path`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["ACTIVATIONS", "Dense", "LSTMLayer", "network_layers", "forward_rows"]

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


