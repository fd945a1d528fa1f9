"""``hdd-rro perf``: how fast the compiled loop is, measured against baselines in the same run.

Workload: thum2009 with the two-sub-filter LTV group filter (Thum et al. eqs. 47-54) and full
runout (RRO table + NRRO modes, sensor and torque noise), ``seconds`` of drive time at 40 kHz.
``samples_per_s`` and ``realtime_factor`` time the whole simulation (runout generation, gain
schedules and loop; the one-time model set-up excluded). The speedups compare the same LTI
computation on identical inputs (the group filter frozen at its t = 0 gains): our kernel vs
``scipy.signal.dlsim`` on the loop's closed-loop state-space model, and vs a plain per-sample
numpy loop (timed on a shorter stretch and scaled per sample, since it is slow).
"""

from __future__ import annotations

import time
from contextlib import contextmanager

import numpy as np
import scipy.signal as sg

from ..compensators.base import Compensator
from ..compensators.group_filter import GroupFilter
from ..data.designs import THUM2009
from ..envs.core import INFO_RECORDS
from ..simulation.loop import load_drive
from ..simulation.simulate import RunoutStream, ServoLoop

__all__ = ["benchmark", "vector_speedup", "vector_parallel_speedup", "dual_stage_speed", "env_throughput",
           "training_throughput", "tiled_kernel_speed", "ENV_WORKLOADS"]


def _best(f, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def _numpy_loop(cl, u: np.ndarray) -> np.ndarray:
    A, B, C, D = cl.A, cl.B, cl.C, cl.D
    x = np.zeros(A.shape[0])
    y = np.empty((len(u), C.shape[0]))
    for k in range(len(u)):
        y[k] = C @ x + D @ u[k]
        x = A @ x + B @ u[k]
    return y


def _numpy_substep_loop(drive, d: np.ndarray, w: np.ndarray, dfine: np.ndarray, n: int) -> np.ndarray:
    """The dual-stage loop of :class:`~hdd_rro_env.simulation.simulate.ServoLoop` written as a plain numpy
    loop over samples, command changes and plant substeps (same matrices, same inputs: ``d`` the
    output disturbance at the samples, RRO included; ``w``/``dfine`` the plant-input force and
    output disturbance per substep): the head position per substep."""
    fs, h, c = drive.fast_system(), drive.command_filters(), drive.controllers()
    P, N, R = drive.n_paths, drive.N, drive.R
    Af, Bv, Bw, Cy = fs.A, fs.B[:, :P], fs.B[:, P], fs.C[0]
    xf, xh, xc = np.zeros(fs.order), np.zeros(h.order), np.zeros(c.order)
    head = np.empty(n * N * R)
    for k in range(n):
        e = Cy @ xf + d[k]
        v = -(c.C @ xc + c.D[:, 0] * e)
        xc = c.A @ xc + c.B[:, 0] * e
        for j in range(N):
            cmd = h.C @ xh + h.D @ v
            xh = h.A @ xh + h.B @ v
            for r in range(R):
                i = (k * N + j) * R + r
                head[i] = Cy @ xf + dfine[i]
                xf = Af @ xf + Bv @ cmd + Bw * w[i]
    return head


def dual_stage_speed(seconds: float = 0.2, repeat: int = 5) -> dict:
    """The IEEJ 2022 dual-stage benchmark (example controller, case 2, the benchmark's
    disturbances at Ts/20): samples/s of the whole simulation (disturbance generation and
    compiled loop) and the compiled loop's speedup over :func:`_numpy_substep_loop` on identical
    inputs (each the best of several runs; the numpy loop on a tenth of the stretch, scaled per
    sample)."""
    from ..data import ieej2022
    from ..simulation.substep_disturbance import SubstepStream

    drive = load_drive("ieej2022", variant=ieej2022.case_variant(2))
    n = int(round(seconds / drive.Ts))

    def full():
        loop = ServoLoop([drive], streams=[SubstepStream(drive, ieej2022.DISTURBANCES, seed=1)])
        return loop.run(n, fine=True)

    full()
    t_full = _best(full, repeat)
    _, _, w, dfine = SubstepStream(drive, ieej2022.DISTURBANCES, seed=2).draw(n)
    table = np.asarray(ieej2022.DISTURBANCES.rro_nm)
    d = dfine[:: drive.N * drive.R] + table[np.arange(n) % len(table)]
    bare = ServoLoop([drive])

    def ours():
        bare.reset()
        return bare.run(n, w=w[None], fine=True, d=d[None])

    ours()
    t_ours = _best(ours, repeat)
    m = max(n // 10, 1)
    t_np = _best(lambda: _numpy_substep_loop(drive, d, w, dfine, m), 3) * n / m
    head = _numpy_substep_loop(drive, d, w, dfine, m)
    check = ours().fine[0, : len(head), 0] + dfine[: len(head)]
    return {"ieej2022_samples_per_s": n / t_full, "ieej2022_realtime_factor": n * drive.Ts / t_full,
            "ieej2022_kernel_samples_per_s": n / t_ours, "ieej2022_speedup_vs_numpy_loop": t_np / t_ours,
            "ieej2022_max_abs_diff_vs_numpy_nm": float(np.max(np.abs(check - head)))}


#: the records an environment's step keeps with a compensator that reads the PES alone
ENV_RECORDS = (*Compensator.records_read, *INFO_RECORDS)


def tiled_kernel_speed(batch: int = 128, seconds: float = 0.2, repeat: int = 3) -> dict:
    """The compiled loop alone on ``batch`` members (thum2009 with the group filter at its t = 0
    gains, each member its own runout and noise) and on the IEEE 2022 dual-stage loop (case 2,
    its disturbances at Ts/20; a tenth of the samples): samples/s batch-innermost
    (``kernel.run_tiled``, tiles of :data:`~hdd_rro_env.simulation.kernel.TILE`) against one member after
    another (``kernel.run_loop``), alternated, each the best of ``repeat``; and whether both gave
    the same numbers bit for bit. Also the tiled loop writing only the records an environment's
    step reads (:data:`ENV_RECORDS`), against member by member writing every record (the loop as
    it ran before both), on long calls and, for thum2009, in calls of one decision interval (as
    an environment step calls it; the fixed cost of a call counts there)."""
    from ..data import ieej2022
    from ..simulation import kernel
    from ..simulation.substep_disturbance import SubstepStream

    thum = load_drive("thum2009")
    gf = GroupFilter.for_drive(thum, THUM2009)
    K0, Z0 = THUM2009.gains_at(0.0)
    frozen = {"K": np.broadcast_to(K0, (batch, 1, len(K0))), "zeta": np.broadcast_to(Z0, (batch, 1, len(Z0)))}
    dual = load_drive("ieej2022", variant=ieej2022.case_variant(2))
    workloads = {
        "thum2009": lambda: (ServoLoop([thum] * batch, gf, streams=[RunoutStream(thum, seed=100 + b)
                                                                     for b in range(batch)]),
                             int(round(seconds / thum.Ts)), {"group_filter": frozen}),
        "ieej2022": lambda: (ServoLoop([dual] * batch, streams=[SubstepStream(dual, ieej2022.DISTURBANCES, seed=b)
                                                                for b in range(batch)]),
                             int(round(seconds / dual.Ts / 10)), {}),
    }

    def run(workload: str, tiled: bool, records=None, per_call: int | None = None, calls: int = 1):
        """Seconds in the compiled loop for ``calls`` calls of ``per_call`` samples (default: one
        call of the workload's samples), the last call's block and the samples."""
        loop, n, gains = workloads[workload]()
        spent, run_block = [], kernel.run_block

        def timed(*args, **_):
            t0 = time.perf_counter()
            if tiled:
                run_block(*args, tiled=True)
            else:  # the loop as it was called before the tiles: the named bundles handed to run_loop
                kernel.run_loop(*args[:-1], *args[-1])
            spent.append(time.perf_counter() - t0)

        threshold = kernel.TILED_FROM
        kernel.run_block, kernel.TILED_FROM = timed, 1  # whatever the batch
        try:
            m = per_call or n
            for _ in range(calls):
                block = loop.run(m, hold=m, records=records, **gains)
            return block, m * calls, sum(spent)
        finally:
            kernel.run_block, kernel.TILED_FROM = run_block, threshold

    out = {}
    for name in workloads:
        a, b = run(name, True), run(name, False)
        turns = [(run(name, True)[2], run(name, False)[2], run(name, True, ENV_RECORDS)[2]) for _ in range(repeat)]
        t_tiled, t_single, t_env = (min(t[i] for t in turns) for i in range(3))
        n = a[1]
        out[f"kernel_{name}_B{batch}_samples_per_s_tiled"] = batch * n / t_tiled
        out[f"kernel_{name}_B{batch}_samples_per_s_member_by_member"] = batch * n / t_single
        out[f"kernel_{name}_B{batch}_samples_per_s_tiled_env_records"] = batch * n / t_env
        out[f"kernel_{name}_tiled_speedup"] = t_single / t_tiled
        out[f"kernel_{name}_tiled_env_records_speedup"] = t_single / t_env
        out[f"kernel_{name}_tiled_identical"] = float(all(np.array_equal(getattr(a[0], f), getattr(b[0], f))
                                                          for f in ("z", "y", "u", "uf", "fail_step")))
    # as HDDTrackFollow-v0 calls it: one call per decision interval (its default), its records only
    from ..envs.config import TrackFollowConfig

    per_call = int(round(TrackFollowConfig().decision_ms * 1e-3 / thum.Ts))
    calls = int(round(seconds / thum.Ts)) // per_call // 4  # a quarter of the samples: 100 calls at 0.2 s
    turns = [(run("thum2009", True, ENV_RECORDS, per_call, calls)[2], run("thum2009", False, None, per_call, calls)[2])
             for _ in range(repeat)]
    t_env, t_single = (min(t[i] for t in turns) for i in range(2))
    n = calls * per_call
    out[f"kernel_thum2009_B{batch}_samples_per_s_decision_calls_tiled_env_records"] = batch * n / t_env
    out[f"kernel_thum2009_B{batch}_samples_per_s_decision_calls_member_by_member"] = batch * n / t_single
    out["kernel_thum2009_decision_calls_speedup"] = t_single / t_env
    return out


def vector_speedup(num_envs: int = 64, steps: int = 20) -> dict:
    """Env-steps/s of the batched HDDTrackFollow-v0 vector env against gymnasium's SyncVectorEnv
    over ``num_envs`` single envs, same seeds and actions."""
    import gymnasium as gym

    from ..envs.vector import HDDTrackFollowVectorEnv

    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (steps, num_envs, 4)).astype(np.float32)

    def run(env) -> float:
        env.reset(seed=0)
        env.step(acts[0])
        t0 = time.perf_counter()
        for a in acts[1:]:
            env.step(a)
        return (steps - 1) * num_envs / (time.perf_counter() - t0)

    batched = run(HDDTrackFollowVectorEnv(num_envs=num_envs))
    sync = run(gym.vector.SyncVectorEnv([lambda: gym.make("HDDTrackFollow-v0") for _ in range(num_envs)]))
    return {"vector_env_steps_per_s": batched, "sync_env_steps_per_s": sync,
            "vector_speedup_vs_sync": batched / sync}


def _vector_rate(num_envs: int, acts: np.ndarray, workers: int = 1, barrier=None) -> tuple[float, list]:
    """Env-steps/s of a batched HDDTrackFollow-v0 vector env of ``num_envs`` members in ``workers``
    shards over the steps of ``acts`` (the first step and the set-up untimed; ``barrier``: waited on
    before the clock starts), and each step's observations and rewards."""
    from ..envs.vector import HDDTrackFollowVectorEnv

    env = HDDTrackFollowVectorEnv(num_envs=num_envs, workers=workers)
    try:
        env.reset(seed=0)
        env.step(acts[0])
        if barrier is not None:
            barrier.wait()
        t0 = time.perf_counter()
        out = [env.step(a)[:2] for a in acts[1:]]
        return (len(acts) - 1) * num_envs / (time.perf_counter() - t0), out
    finally:
        env.close()


def _independent(num_envs: int, acts: np.ndarray, barrier, results) -> None:
    """Put the seconds a one-process env of ``num_envs`` members took over ``acts``."""
    results.put((len(acts) - 1) * num_envs / _vector_rate(num_envs, acts, barrier=barrier)[0])


def _independent_rate(num_envs: int, acts: np.ndarray, workers: int) -> float:
    """Env-steps/s of ``workers`` processes that each step their own share of the members in a
    one-process env, started together, never talking to each other: what this machine's cores give
    this work without any communication (the ceiling of a sharded env)."""
    from ..processes import forkserver

    shares = np.diff(np.linspace(0, num_envs, workers + 1).round().astype(int))
    with forkserver() as ctx:
        barrier, results = ctx.Barrier(workers), ctx.Queue()
        procs = [ctx.Process(target=_independent, args=(int(n), acts[:, :n], barrier, results)) for n in shares]
        for p in procs:
            p.start()
        seconds = [results.get() for _ in procs]
        for p in procs:
            p.join()
    return (len(acts) - 1) * num_envs / max(seconds)  # done when the slowest share is


def vector_parallel_speedup(num_envs: int = 256, steps: int = 160, workers: int | None = None,
                            repeat: int = 3) -> dict:
    """Env-steps/s of the batched HDDTrackFollow-v0 vector env at ``num_envs`` members in one
    process against the same members in ``workers`` shards (the calling process and worker
    processes; default: every core), same seeds and actions, and whether they gave the same
    observations and rewards bit for bit. The default 160 steps are four 40-decision episodes:
    every member's next-step autoreset is timed three times, as in training.

    ``repeat`` times in turn: one process, the sharded env, and ``workers`` independent processes
    with a share of the members each (no communication: the machine's ceiling for this work); the
    speedups are the medians of each turn's ratios to its one-process figure, so that a slow moment
    of the machine weighs on both sides of a ratio."""
    from ..processes import default_workers

    workers = workers or default_workers()
    rng = np.random.default_rng(1)
    acts = rng.uniform(-1, 1, (steps, num_envs, 4)).astype(np.float32)
    ones, manys, ceilings, same = [], [], [], True
    for _ in range(repeat):
        one, a = _vector_rate(num_envs, acts)
        many, b = _vector_rate(num_envs, acts, workers)
        same &= all(np.array_equal(x[0], y[0]) and np.array_equal(x[1], y[1]) for x, y in zip(a, b))
        ones.append(one)
        manys.append(many)
        ceilings.append(_independent_rate(num_envs, acts, workers))
    ones = np.array(ones)
    return {f"vector_env_{num_envs}_steps_per_s_one_core": float(np.median(ones)),
            f"vector_env_{num_envs}_steps_per_s_{workers}_workers": float(np.median(manys)),
            "vector_env_parallel_speedup": float(np.median(np.array(manys) / ones)),
            "vector_env_parallel_ceiling": float(np.median(np.array(ceilings) / ones)),
            "vector_env_parallel_identical": float(same)}


#: the workloads of :func:`env_throughput`: (env id, env keywords)
ENV_WORKLOADS = {
    "thum2009_nominal": ("HDDTrackFollow-v0", {}),
    "thum2009_field": ("HDDTrackFollow-v0", {"scenario": "field"}),
    "trackseek_field": ("HDDTrackSeek-v0", {"scenario": "field"}),
    "ieej2022": ("HDDTrackFollow-v0", {"drive": "ieej2022", "scenario": "field"}),
}


class _ZeroPolicy:
    """The zero action every interval (absolute mode: every gain at its lower bound), for timing."""

    def __init__(self, env) -> None:
        self.shape = env.single_action_space.shape

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        return np.zeros((len(obs), *self.shape), np.float32), state


@contextmanager
def _clocked(parts: dict[str, float], targets):
    """Add the seconds spent in each (owner, attribute, part) of ``targets`` to ``parts[part]``
    while the block runs (the attributes wrapped, then restored)."""
    saved = []
    for owner, name, part in targets:
        f = getattr(owner, name)
        saved.append((owner, name, f))

        def timed(*a, _f=f, _part=part, **k):
            t0 = time.perf_counter()
            try:
                return _f(*a, **k)
            finally:
                parts[_part] += time.perf_counter() - t0

        setattr(owner, name, timed)
    try:
        yield parts
    finally:
        for owner, name, f in saved:
            setattr(owner, name, f)


def env_throughput(batches=(32, 256), repeat: int = 3, workloads=None) -> dict:
    """PES samples/s of ``evaluate_policy`` (a constant policy, fresh held-out seeds each run) for
    each of ``ENV_WORKLOADS`` and batch size, against the compiled loop's own samples/s inside the
    same run (its time in ``kernel.run_block``), and the shares of the time in episode resets, noise
    draws, the loop and the rest (Python: stepping, observations, rewards, seeks). Each figure is
    the run with the shortest total of ``repeat``."""
    from ..envs.core import BatchedCore
    from ..simulation import kernel
    from ..simulation.simulate import ServoLoop
    from .evaluation import evaluate_policy

    out = {}
    targets = [(kernel, "run_block", "kernel"), (ServoLoop, "_draw_inputs", "draws"),
               (BatchedCore, "reset_members", "reset")]
    for name, (env_id, kw) in (workloads or ENV_WORKLOADS).items():
        evaluate_policy(_ZeroPolicy, env_id, 2, **kw)  # compile, build the drives
        for B in batches:
            best = None
            for r in range(repeat):
                with _clocked(dict.fromkeys(("kernel", "draws", "reset"), 0.0), targets) as parts:
                    t0 = time.perf_counter()
                    res = evaluate_policy(_ZeroPolicy, env_id, B, seed0=900_000 + 10_000 * r, **kw)
                    total = time.perf_counter() - t0
                if best is None or total < best[0]:
                    best = (total, dict(parts), int(res.lengths.sum()))
            total, parts, samples = best
            key = f"env_{name}_B{B}"
            out[f"{key}_samples_per_s"] = samples / total
            out[f"{key}_kernel_samples_per_s"] = samples / parts["kernel"]
            out[f"{key}_ratio_to_kernel"] = parts["kernel"] / total
            for part, t in parts.items():
                out[f"{key}_share_{part}"] = t / total
            out[f"{key}_share_python"] = 1.0 - sum(parts.values()) / total
    return out


def training_throughput(timesteps: int = 8192, env_id: str = "HDDTrackFollow-v0") -> dict:
    """Env steps/s of PPO training with the package's default settings for ``env_id`` (the
    ``agents`` hyperparameters, their number of envs) over ``timesteps`` steps after one untimed
    rollout, and the share of that time SB3 itself takes (rollout bookkeeping, the policy's
    forward passes and the updates: everything outside the vector env's reset and step)."""
    from hdd_rro_env.agents.train import build_training

    model, venv, _, hp, _ = build_training("ppo", env_id, 0, "group-filter")
    unit = hp["kwargs"].get("n_steps", 1) * hp["n_envs"]
    model.learn(total_timesteps=unit)  # compile, warm up
    steps = -(-timesteps // unit) * unit
    env = venv.unwrapped  # the package's vector env under SB3's wrappers
    with _clocked({"env": 0.0}, [(env, "step_wait", "env"), (env, "reset", "env")]) as parts:
        t0 = time.perf_counter()
        model.learn(total_timesteps=steps, reset_num_timesteps=False)
        total = time.perf_counter() - t0
    return {"ppo_training_env_steps_per_s": steps / total, "ppo_training_share_sb3": 1.0 - parts["env"] / total,
            "ppo_training_n_envs": float(hp["n_envs"])}


#: the longest drive time benchmarked (s): each timed run is repeated, so an hour would take hours
MAX_SECONDS = 60.0


def benchmark(seconds: float = 2.0, repeat: int = 9, extra: dict | None = None, env_batches=(32, 256),
              training_steps: int = 8192) -> dict:
    """Run the benchmark; returns the ``hdd-rro perf --format json`` object: the loop, the
    vector envs, the dual-stage loop, :func:`env_throughput` at ``env_batches`` and (unless
    ``training_steps`` is 0) :func:`training_throughput`, which needs the ``[train]`` extra."""
    if not (0.1 <= seconds <= MAX_SECONDS):
        raise ValueError(f"seconds must be in [0.1, {MAX_SECONDS:g}] s of drive time, got {seconds}")
    drive = load_drive("thum2009")
    gf = GroupFilter.for_drive(drive, THUM2009)
    n = int(round(seconds / drive.Ts))
    t = np.arange(n) * drive.Ts

    # set-up (model building, runout calibration) is done once per drive and is not timed
    loop = ServoLoop([drive], gf, streams=[RunoutStream(drive, seed=1)])

    def full():
        loop.reset()
        K, Z = THUM2009.gains_at(t)
        return loop.run(n, group_filter={"K": K[None], "zeta": Z[None]})

    full()  # compile / warm caches
    t_full = _best(full, repeat)

    # the same LTI loop three ways, identical inputs: runout and noise as recorded by a run
    K0, Z0 = THUM2009.gains_at(0.0)
    frozen = {"K": K0[None, None], "zeta": Z0[None, None]}
    rec = ServoLoop([drive], gf, streams=[RunoutStream(drive, seed=2)]).run(n, hold=n, group_filter=frozen)
    _, sen, frc, _ = RunoutStream(drive, seed=2).draw(n)  # the same draws the recorded run used
    dn = rec.rro + rec.nrro_out
    bare = ServoLoop([drive], gf)

    def ours():
        bare.reset()
        return bare.run(n, hold=n, d=dn, w=frc[None], sensor=sen[None], group_filter=frozen)

    ours()
    t_ours = _best(ours, repeat)
    cl = drive.closed_loop(gf.discrete(K0, Z0))
    u = np.column_stack([dn[0], sen, frc])
    dl = cl.to_dlti()
    t_dlsim = _best(lambda: sg.dlsim(dl, u), 3)
    m = min(n, 20_000)
    t_np = _best(lambda: _numpy_loop(cl, u[:m]), 1) * n / m
    out = {
        "samples_per_s": n / t_full,
        "realtime_factor": (n * drive.Ts) / t_full,
        "speedup_vs_dlsim": t_dlsim / t_ours,
        "speedup_vs_numpy_loop": t_np / t_ours,
        "kernel_samples_per_s": n / t_ours,
        "drive_seconds": n * drive.Ts,
        "samples": n,
    }
    out.update(tiled_kernel_speed())
    out.update(vector_speedup())
    out.update(vector_parallel_speedup())
    out.update(dual_stage_speed())
    out.update(env_throughput(env_batches))
    if training_steps:
        out.update(training_throughput(training_steps))
    if extra:
        out.update(extra)
    return out
