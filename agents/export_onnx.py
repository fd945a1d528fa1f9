"""A decision path (:class:`~hdd_rro_env.agents.decision_path.DecisionPath`) as an ONNX model,
through torch's exporter, and run with onnxruntime (the ``[export]`` extra).

Inputs: ``obs`` (1, obs_dim) float32; ``ref`` (1, ref_dim), the rule's gains at this decision
(residual mode) then the guard's centre (a guard that follows the schedule), only when the path
reads them; ``state`` (1, 2·hidden), the LSTM's [h, c], only for
a recurrent agent. Outputs: ``gains`` (1, n_gains), ``action`` (1, n_gains), the deterministic action in [-1, 1] (the
observation's next action entries) and, for a recurrent agent, ``state_out``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .decision_path import DecisionPath

__all__ = ["write_onnx", "OnnxRunner"]


def _module(path: DecisionPath):
    import torch
    from torch import nn

    t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float32))  # noqa: E731

    class Decision(nn.Module):
        def __init__(self):
            super().__init__()
            self.norm = path.obs_mean is not None
            if self.norm:
                self.register_buffer("mean", t(path.obs_mean))
                self.register_buffer("std", t(path.obs_std))
            self.H = 0 if path.lstm is None else path.lstm.hidden
            if self.H:
                L = path.lstm
                for k in ("w_ih", "w_hh", "b_ih", "b_hh"):
                    self.register_buffer(k, t(getattr(L, k)))
            self.acts = [layer.activation for layer in path.layers]
            for k, layer in enumerate(path.layers):
                self.register_buffer(f"W{k}", t(layer.weight))
                self.register_buffer(f"B{k}", t(layer.bias))
            self.laws = path.laws
            if path.guard is not None and path.guard.around == "steady":
                self.register_buffer("guard_lo", t(np.array(path.guard.lo)[None]))
                self.register_buffer("guard_hi", t(np.array(path.guard.hi)[None]))

        def forward(self, obs, ref=None, state=None):
            x = obs
            if self.norm:
                x = torch.clamp((x - self.mean) / self.std, -path.clip_obs, path.clip_obs)
            new_state = None
            if self.H:
                H = self.H
                h, c = state[:, :H], state[:, H:]
                z = x @ self.w_ih.T + self.b_ih + h @ self.w_hh.T + self.b_hh
                c = torch.sigmoid(z[:, H:2 * H]) * c + torch.sigmoid(z[:, :H]) * torch.tanh(z[:, 2 * H:3 * H])
                h = torch.sigmoid(z[:, 3 * H:]) * torch.tanh(c)
                x, new_state = h, torch.cat([h, c], dim=1)
            for k, act in enumerate(self.acts):
                x = x @ getattr(self, f"W{k}").T + getattr(self, f"B{k}")
                x = torch.tanh(x) if act == "tanh" else torch.relu(x) if act == "relu" else x
            if path.squash:
                x = torch.tanh(x)
            a = torch.clamp(x, -1.0, 1.0)
            cols = []
            for i, law in enumerate(self.laws):
                ai = a[:, i:i + 1]
                u = (ai + 1.0) * 0.5
                if law.kind == "linear":
                    g = law.lo + (law.hi - law.lo) * u
                elif law.kind == "log":
                    g = law.lo * torch.exp(u * math.log(law.hi / law.lo))
                elif law.kind == "switch":
                    g = (ai > 0).to(a.dtype)
                elif law.kind == "scale":
                    e = torch.clamp(law.base + ai, -1.0, 1.0)
                    g = torch.clamp(ref[:, i:i + 1] * torch.exp(e * math.log(law.ratio)), law.lo, law.hi)
                else:  # toggle
                    on = ref[:, i:i + 1] > 0.5
                    g = torch.where(on, (ai > -0.5).to(a.dtype), (ai > 0.5).to(a.dtype))
                cols.append(g)
            gains = torch.cat(cols, dim=1)
            g = path.guard
            if g is not None:  # the guard: the gains into the certified box
                if g.around == "schedule":
                    c = ref[:, path.ref_dim - path.n_gains:]
                    r = torch.tensor(g.ratio, dtype=c.dtype) if isinstance(g.ratio, tuple) else g.ratio
                    lo, hi = c / r, c * r
                else:
                    lo, hi = self.guard_lo, self.guard_hi
                gains = torch.minimum(torch.maximum(gains, lo), hi)
            return (gains, a) if new_state is None else (gains, a, new_state)

    return Decision().eval()


def _inputs(path: DecisionPath) -> tuple[list[str], tuple]:
    import torch

    names, args = ["obs"], [torch.zeros(1, path.obs_dim)]
    if path.relative:
        names.append("ref")
        args.append(torch.full((1, path.ref_dim), 0.05))
    if path.state_dim:
        names.append("state")
        args.append(torch.zeros(1, path.state_dim))
    return names, tuple(args)


def write_onnx(path: DecisionPath, file: str | Path) -> Path:
    """Export ``path`` to the ONNX model ``file`` with torch's exporter."""
    import warnings

    import torch

    names, args = _inputs(path)
    module = _module(path)

    def call(*xs):
        d = dict(zip(names, xs))
        return module(d["obs"], d.get("ref"), d.get("state"))

    class Wrapped(torch.nn.Module):
        def forward(self, *xs):
            return call(*xs)

    outputs = ["gains", "action", "state_out"] if path.state_dim else ["gains", "action"]
    file = Path(file)
    file.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(Wrapped(), args, str(file), input_names=names, output_names=outputs, dynamo=False)
    return file


class OnnxRunner:
    """One decision at a time through onnxruntime: ``run(obs, ref, state) -> (gains, action, state)``."""

    def __init__(self, file: str | Path, path: DecisionPath):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = opts.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(file), opts, providers=["CPUExecutionProvider"])
        self.path = path
        self.inputs = [i.name for i in self.session.get_inputs()]

    def run(self, obs, ref=None, state=None):
        feed = {"obs": np.asarray(obs, np.float32).reshape(1, -1)}
        if "ref" in self.inputs:
            feed["ref"] = np.asarray(ref, np.float32).reshape(1, -1)
        if "state" in self.inputs:
            feed["state"] = (self.path.zero_state() if state is None else np.asarray(state, np.float32)).reshape(1, -1)
        out = self.session.run(None, feed)
        return out[0][0], out[1][0], (out[2][0] if len(out) > 2 else self.path.zero_state())
