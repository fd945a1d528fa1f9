"""A decision path (:class:`~hdd_rro_env.agents.decision_path.DecisionPath`) as one C99
header/source pair: float32 weights, no dependency beyond the C library's ``<math.h>``.

The interface (``NAME`` the export's name)::

    #define NAME_OBS_DIM, NAME_N_GAINS, NAME_STATE_DIM, NAME_RELATIVE, NAME_N_REF
    void NAME_reset(float state[]);   /* an episode's start (NAME_STATE_DIM floats; none: NULL) */
    void NAME_decide(const float obs[], const float ref[], float state[], float action[], float gains[]);

``ref`` (``NAME_N_REF`` floats) is the rule's gains at this decision when the agent acts
relative to a rule, then, for an agent trained with a guard that follows the rule's schedule,
the guard's centre (``NAME_RELATIVE`` 1; otherwise it is not read and may be NULL); ``state``
the LSTM's h and c, updated in place; ``action`` receives the deterministic action in [-1, 1],
which the env's next observation carries (its action entries), and ``gains`` the physical gains.
One call is one decision: normalization, network, clip, gain laws and the guard's box.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from hdd_rro_env.envs.config import guard_text

from .decision_path import DecisionPath

__all__ = ["write_c", "compile_shared", "time_per_decision", "CCompilerMissing", "c_identifier"]


class CCompilerMissing(RuntimeError):
    """No C compiler (``cc``) on this machine."""


def c_identifier(name: str) -> str:
    """``name`` as a C identifier prefix: lower case, every other character an underscore."""
    s = re.sub(r"[^0-9a-zA-Z_]", "_", name).lower().strip("_") or "policy"
    return f"p_{s}" if s[0].isdigit() else s


def _f(x: float) -> str:
    """A float32 literal that reads back to the same float32."""
    v = float(np.float32(x))
    if math.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    return f"{v:.9g}f" if ("e" in f"{v:.9g}" or "." in f"{v:.9g}") else f"{v:.1f}f"


def _array(name: str, a: np.ndarray) -> str:
    flat = np.asarray(a, dtype=np.float32).ravel()
    body = ",\n".join("    " + ", ".join(_f(v) for v in flat[i:i + 6]) for i in range(0, len(flat), 6))
    return f"static const float {name}[{len(flat)}] = {{\n{body}\n}};\n"


def _law_code(i: int, law) -> str:
    a, r, g = f"a[{i}]", f"ref[{i}]", f"gains[{i}]"
    lo, hi = _f(law.lo), _f(law.hi)
    if law.kind == "linear":
        return f"    {g} = {lo} + ({hi} - {lo}) * (({a} + 1.0f) * 0.5f);"
    if law.kind == "log":
        return f"    {g} = {lo} * expf((({a} + 1.0f) * 0.5f) * {_f(math.log(law.hi / law.lo))});"
    if law.kind == "switch":
        return f"    {g} = {a} > 0.0f ? 1.0f : 0.0f;"
    if law.kind == "scale":
        return (f"    {g} = clampf({r} * expf(clampf({_f(law.base)} + {a}, -1.0f, 1.0f) * "
                f"{_f(math.log(law.ratio))}), {lo}, {hi});")
    return f"    {g} = ({r} > 0.5f ? {a} > -0.5f : {a} > 0.5f) ? 1.0f : 0.0f;"


def write_c(path: DecisionPath, out_dir: str | Path, name: str | None = None) -> tuple[Path, Path]:
    """Write ``NAME.h`` and ``NAME.c`` for ``path`` into ``out_dir`` (NAME: ``name`` or the
    agent's, as a C identifier); returns their paths."""
    p = c_identifier(name or Path(path.name).name)
    P = p.upper()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    H = path.lstm.hidden if path.lstm is not None else 0
    widths = [layer.weight.shape[0] for layer in path.layers] + [H, path.obs_dim]
    names = ", ".join(f'"{n}"' for n in path.gain_names)
    g = path.guard
    # the header stays ASCII: a compiler for a servo processor need not read UTF-8 comments
    guard = "" if g is None else " with the guard " + guard_text(g.ratio, g.around).replace("×", "x").replace("±", "+-")
    header = f"""/* {p}.h: the decision path of the agent {path.name}, exported by hdd-rro export.
 * trained on {path.meta.get('env_id')} ({path.meta.get('drive')}, {path.meta.get('scenario')} episodes),
 * compensator {path.meta.get('compensator')}, action mode {path.meta.get('action_mode')}{guard}, one decision
 * every {1e3 * path.meta.get('decision_s', float('nan')):.6g} ms. Gains in order: {', '.join(path.gain_names)}. */
#ifndef {P}_H
#define {P}_H

#define {P}_OBS_DIM {path.obs_dim}
#define {P}_N_GAINS {path.n_gains}
#define {P}_STATE_DIM {path.state_dim}
#define {P}_RELATIVE {int(path.relative)}
#define {P}_N_REF {path.ref_dim}

extern const char *const {p}_gain_names[{P}_N_GAINS];

/* the state at an episode's start (h = c = 0); state may be NULL when {P}_STATE_DIM is 0 */
void {p}_reset(float state[]);

/* one decision: obs ({P}_OBS_DIM floats, as the env gives them), ref ({P}_N_REF floats: the rule's
 * gains at this decision, then the guard's centre where it follows the schedule; read only when
 * {P}_RELATIVE, else may be NULL), state (updated in place) -> action
 * (the deterministic action in [-1, 1]: the next observation's action entries) and gains */
void {p}_decide(const float obs[], const float ref[], float state[], float action[], float gains[]);

#endif
"""
    parts = [f"/* {p}.c: see {p}.h. float32 weights; C99 and <math.h> only. */\n",
             f'#include <math.h>\n#include <stddef.h>\n#include "{p}.h"\n\n',
             f"const char *const {p}_gain_names[{P}_N_GAINS] = {{{names}}};\n\n",
             "static float clampf(float x, float lo, float hi) { return x < lo ? lo : (x > hi ? hi : x); }\n",
             "static float sigmoidf(float x) { return 1.0f / (1.0f + expf(-x)); }\n" if path.lstm is not None else "",
             "\n",
             "/* y = act(W x + b), W row-major (n_out, n_in); act 0 none, 1 tanh, 2 relu */\n"
             "static void dense(const float *W, const float *b, const float *x, int n_in, int n_out, int act, "
             "float *y) {\n"
             "    for (int o = 0; o < n_out; ++o) {\n"
             "        float s = 0.0f;\n"
             "        for (int i = 0; i < n_in; ++i) s += W[o * n_in + i] * x[i];\n"
             "        s += b[o];\n"
             "        y[o] = act == 1 ? tanhf(s) : (act == 2 ? (s > 0.0f ? s : 0.0f) : s);\n"
             "    }\n}\n\n"]
    if path.obs_mean is not None:
        parts += [_array("OBS_MEAN", path.obs_mean), _array("OBS_STD", path.obs_std)]
    if path.lstm is not None:
        L = path.lstm
        parts += [_array("LSTM_W_IH", L.w_ih), _array("LSTM_W_HH", L.w_hh), _array("LSTM_B_IH", L.b_ih),
                  _array("LSTM_B_HH", L.b_hh)]
    for k, layer in enumerate(path.layers):
        parts += [_array(f"W{k}", layer.weight), _array(f"B{k}", layer.bias)]
    act = {"none": 0, "tanh": 1, "relu": 2}
    body = [f"void {p}_reset(float state[]) {{"]
    body += [f"    for (int i = 0; i < {P}_STATE_DIM; ++i) state[i] = 0.0f;"] if H else ["    (void)state;"]
    body += ["}", "",
             f"void {p}_decide(const float obs[], const float ref[], float state[], float a[], float gains[]) {{",
             f"    float x[{max(widths)}], y[{max(widths)}];"]
    if not path.relative:
        body.append("    (void)ref;")
    if not H:
        body.append("    (void)state;")
    if path.obs_mean is not None:
        body.append(f"    for (int i = 0; i < {path.obs_dim}; ++i) "
                    f"x[i] = clampf((obs[i] - OBS_MEAN[i]) / OBS_STD[i], {_f(-path.clip_obs)}, {_f(path.clip_obs)});")
    else:
        body.append(f"    for (int i = 0; i < {path.obs_dim}; ++i) x[i] = obs[i];")
    n_in = path.obs_dim
    if H:
        body += ["    { /* LSTM: gates i, f, g, o; state = [h, c] */",
                 f"        float z[{4 * H}], *h = state, *c = state + {H};",
                 f"        for (int r = 0; r < {4 * H}; ++r) {{",
                 "            float s = 0.0f, t = 0.0f;",
                 f"            for (int i = 0; i < {n_in}; ++i) s += LSTM_W_IH[r * {n_in} + i] * x[i];",
                 f"            for (int i = 0; i < {H}; ++i) t += LSTM_W_HH[r * {H} + i] * h[i];",
                 "            z[r] = s + LSTM_B_IH[r] + t + LSTM_B_HH[r];",
                 "        }",
                 f"        for (int j = 0; j < {H}; ++j) {{",
                 f"            c[j] = sigmoidf(z[{H} + j]) * c[j] + sigmoidf(z[j]) * tanhf(z[{2 * H} + j]);",
                 f"            h[j] = sigmoidf(z[{3 * H} + j]) * tanhf(c[j]);",
                 "            x[j] = h[j];",
                 "        }",
                 "    }"]
        n_in = H
    src, dst = "x", "y"
    for k, layer in enumerate(path.layers):
        n_out = layer.weight.shape[0]
        body.append(f"    dense(W{k}, B{k}, {src}, {n_in}, {n_out}, {act[layer.activation]}, {dst});")
        src, dst, n_in = dst, src, n_out
    squash = f"tanhf({src}[i])" if path.squash else f"{src}[i]"
    body.append(f"    for (int i = 0; i < {P}_N_GAINS; ++i) a[i] = clampf({squash}, -1.0f, 1.0f);")
    body += [_law_code(i, law) for i, law in enumerate(path.laws)]
    g = path.guard
    if g is not None:  # the guard: the gains into the certified box
        if g.around == "schedule":
            c = f"ref[{path.ref_dim - path.n_gains} + i]"
            if isinstance(g.ratio, tuple):  # a ratio per gain
                parts.append(_array("GUARD_RATIO", np.array(g.ratio)))
                r = "GUARD_RATIO[i]"
            else:
                r = _f(g.ratio)
            body.append(f"    for (int i = 0; i < {P}_N_GAINS; ++i) "
                        f"gains[i] = clampf(gains[i], {c} / {r}, {c} * {r});")
        else:
            parts += [_array("GUARD_LO", np.array(g.lo)), _array("GUARD_HI", np.array(g.hi))]
            body.append(f"    for (int i = 0; i < {P}_N_GAINS; ++i) "
                        "gains[i] = clampf(gains[i], GUARD_LO[i], GUARD_HI[i]);")
    body.append("}")
    parts.append("\n" + "\n".join(body) + "\n")
    h_file, c_file = out / f"{p}.h", out / f"{p}.c"
    h_file.write_text(header)
    c_file.write_text("".join(parts))
    return h_file, c_file


def _cc() -> str:
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        raise CCompilerMissing("no C compiler found (cc, gcc or clang on PATH)")
    return cc


CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-Werror")


def compile_shared(c_file: str | Path, out: str | Path) -> Path:
    """Compile ``c_file`` strictly (C99, every warning an error) into the shared library ``out``."""
    r = subprocess.run([_cc(), *CFLAGS, "-shared", "-fPIC", "-o", str(out), str(c_file), "-lm"],
                       capture_output=True, text=True)
    if r.returncode:
        raise RuntimeError(f"{c_file}: the C compiler failed:\n{r.stderr}")
    return Path(out)


_TIMER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>
#include "{p}.h"
int main(void) {{
    static float obs[{P}_OBS_DIM], ref[{P}_N_REF + 1], state[{P}_STATE_DIM + 1], action[{P}_N_GAINS],
        gains[{P}_N_GAINS];
    volatile float sink = 0.0f;
    struct timespec t0, t1;
    for (int i = 0; i < {P}_OBS_DIM; ++i) obs[i] = 0.1f * (float)(i % 7) - 0.3f;
    for (int i = 0; i < {P}_N_REF; ++i) ref[i] = 0.05f;
    {p}_reset(state);
    double best = 1e30;
    for (int rep = 0; rep < 7; ++rep) {{
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (int k = 0; k < {n}; ++k) {{
            obs[k % {P}_OBS_DIM] += 1e-7f;
            {p}_decide(obs, ref, state, action, gains);
            sink += gains[0];
        }}
        clock_gettime(CLOCK_MONOTONIC, &t1);
        double s = (t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec);
        if (s < best) best = s;
    }}
    printf("%.6e\n", best / {n});
    return sink == 12345.0f;
}}
"""


def time_per_decision(h_file: str | Path, c_file: str | Path, decisions: int = 20_000) -> float:
    """The C export's time per decision on this machine (s): the fastest of seven runs of
    ``decisions`` calls, compiled with -O2 (the export's own flags)."""
    h_file, c_file = Path(h_file), Path(c_file)
    p = h_file.stem
    with tempfile.TemporaryDirectory() as tmp:
        main = Path(tmp) / "timer.c"
        main.write_text(_TIMER.format(p=p, P=p.upper(), n=int(decisions)))
        exe = Path(tmp) / "timer"
        r = subprocess.run([_cc(), *CFLAGS[:2], f"-I{h_file.parent}", "-o", str(exe), str(main), str(c_file), "-lm"],
                           capture_output=True, text=True)
        if r.returncode:
            raise RuntimeError(f"the timing program did not compile:\n{r.stderr}")
        out = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120)
        return float(out.stdout.split()[0])
