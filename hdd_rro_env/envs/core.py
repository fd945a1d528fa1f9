"""The batched environment core: B independent episodes advanced by one compiled call per step.

Single environments (B = 1), the Gymnasium vector environment and the SB3 VecEnv adapter all
run this class, so a member of a batch reproduces the single environment of the same seed bit
for bit. Decisions → gains (the compensator's action map), the loop
(:class:`~hdd_rro_env.simulation.simulate.ServoLoop`), signals → observation and reward.

The add-on compensator is any registered one (``compensator=``, :mod:`hdd_rro_env.compensators`):
Thum et al.'s group filter, the AFC family, Pérez Arancibia et al.'s adaptive-repetitive stages,
the repetitive PTCs or a user's linear add-on. The core builds it from its spec and never names a
family: the compensator's action map turns the action into its schedulable gains, its
``kernel_gains`` routes them to its kernel stages, and its ``error_signal`` says which PES the
servo regulates — with an AFC at the reference that is PES - a (observation, reward, off-track
check): the head follows the corrected (ideal) track, not the written-in one.

Observation (float32, ``obs_names`` lists them in order):
  pes_rms        RMS PES of the last interval / pes_obs_scale (tracks), clipped to [0, 50]
  pes_peak       max |PES| of the last interval / off-track limit, clipped to [0, 2]
  pes_rms_window RMS PES over the harmonic window / pes_obs_scale, clipped to [0, 50]
  h{f}_amp, h{f}_cos, h{f}_sin  per compensated harmonic f: amplitude of the PES at f over the
                 harmonic window / pes_obs_scale (clipped to [0, 50]) and its phase against the
                 disk's angular position (servo sector 0 = phase 0)
  pes_band_<lo>_<hi>  (pes_bands_hz only) per band, log10 of the PES's RMS in [lo, hi) Hz /
                 pes_obs_scale, averaged over the harmonic windows since arrival (or the last
                 seek): Hann-windowed periodograms of the window less its mean, one per interval
                 once the window is full (-6 before that), clipped to [-6, 2]
  a_<gain>       the last action in [-1, 1], one per schedulable gain in the compensator's order
                 (group filter a_K{i}, a_zeta{i} — absolute mode: the gains in force; residual
                 mode: their log-scale factors on the design's schedule; AFC a_mu, a_kalman_r;
                 adaptive-repetitive a_mu, a_forget, a_u1_scale or a_ko_scale; RPTC a_learn,
                 a_alpha); harmonic features only for compensators that name harmonics
  t_since        time since arrival (or since the last seek) / reference period, in [0, 1]
  (seek only) seek_dist  last seek distance / max seek distance, in [-1, 1]
  (observe_case only) plant_case  the episode's plant case k / number of cases (0: nominal)
Everything is measurable on a drive: the true RRO never enters (and the plant case only when
``observe_case`` asks for it: by default a scheduler has to infer it from what it observes).

A scenario set other than ``nominal`` (``scenario=``, :mod:`hdd_rro_env.envs.scenarios`) adds hidden
draws from their own stream of the episode seed: the plant of each head, the NRRO level, the RRO
line's harmonic by zone (each head its own disk surface), head switches at seeks (the plant
switched without a jump, :meth:`~hdd_rro_env.simulation.simulate.ServoLoop.switch_drive`); ``info`` reports
them (``variation`` at reset, ``head``, ``line_offset_harmonics``, ``nrro_level``), the
observation does not.

Dual-stage drives (ieej2022): the compensator's add-on enters the PES (group filter, AFC at the
reference) and so acts through both controllers, or the primary (VCM) input; the loop records the
head position and each actuator's output at the plant substeps, and ``info`` adds the interval's
secondary-actuator stroke max |y_pzt| (``stroke_nm``) and the episode's 3σ of the absolute head
position at the substep rate (``head_sigma3_pct_pitch``, the benchmark's metric). A drive with its
own substep-rate disturbance model (DriveSpec.substep_disturbance) runs it instead of the
package's runout models: a fresh seeded realization per episode, its level × the episode's NRRO
level.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
from gymnasium.error import ResetNeeded
from numpy.lib.stride_tricks import sliding_window_view
from scipy import signal as sg

from ..compensators import registry
from ..compensators.base import BuildContext
from ..data import drives
from ..data.drives import PlantVariation
from ..simulation import runout
from ..simulation.blas_threads import one_thread
from ..simulation.loop import load_drive
from ..simulation.runout import NRROModel, NRROSpec, RROSpec, TrackRunout
from ..simulation.simulate import RunoutStream, ServoLoop
from ..simulation.substep_disturbance import SubstepStream
from ..simulation.substep_disturbance import model as substep_model
from . import scenarios
from .config import TrackFollowConfig, TrackSeekConfig, _is_int, _is_real, check_seed
from .episode_state import EpisodeState

__all__ = ["BatchedCore"]


#: the most memory a batch's noise drawn ahead may take (bytes)
PREFETCH_BYTES = 256 * 2**20

#: the range of a band-power feature, log10(RMS / pes_obs_scale)
_BAND_LOG_RANGE = (-6.0, 2.0)
#: the runout records a step's ``info`` reports (kept beside the compensator's ``records_read``)
INFO_RECORDS = ("rro", "nrro_out")


def _options_key(options: dict | None):
    """A hashable key of reset ``options`` (equal keys: equal episodes), or None when they hold
    something without a faithful text form (such a member computes its own episode)."""
    if not options:
        return ""
    try:
        return json.dumps(options, sort_keys=True, default=lambda o: repr(o) if isinstance(o, PlantVariation) else
                          _no_key())
    except (TypeError, ValueError):
        return None


def _no_key():
    raise TypeError("no key")


def _episode_rng(seed: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), 0x45_50])))  # "EP"


class BatchedCore:
    """B episodes of HDDTrackFollow (or HDDTrackSeek when ``config`` is a TrackSeekConfig)."""

    @one_thread()  # the drive, runout and compensator builds: the same rounding in every process
    def __init__(self, config: TrackFollowConfig, num_envs: int = 1) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.cfg = c = config
        self.seek = isinstance(c, TrackSeekConfig)
        self.B = num_envs
        self.drive = load_drive(c.drive)
        rro_spec = RROSpec(ecc_amplitude_tracks=c.ecc_amplitude_tracks, written_in_rms_tracks=c.written_in_rms_tracks,
                           lines=tuple(c.rro_lines), written_in_corner_hz=c.written_in_corner_hz)
        self.rro = runout.surface(self.drive, rro_spec, c.disk_seed)
        self._rro_spec = rro_spec
        self.field = scenarios.get(c.scenario, c.drive)
        self._surfaces = {(c.disk_seed, 0): self.rro}  # (surface seed, line offset) → its TrackRunout
        self._seek_moves: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # distance (tracks) → _seek_profile
        self.nrro = NRROModel(self.drive, NRROSpec(rpes_nrpes_ratio=c.rpes_nrpes_ratio), self.rro)
        spec = registry.get(c.compensator)
        ctx = BuildContext(self.drive, c, self.rro, self.nrro, spec.parse_options(c.compensator_options), num_envs)
        try:
            self.compensator = spec.build(spec, ctx)
        except ValueError as exc:
            raise ValueError(f"compensator={c.compensator!r} cannot be built on drive={c.drive!r}: {exc}") from None
        self.compensator.check_contract()
        self.gain_map = self.compensator.action_map
        self.harmonics_hz = tuple(self.compensator.harmonics_hz)
        pitch = self.pitch = self.drive.spec.track_pitch_nm
        self.n_interval = c.samples_per_decision
        self.n_steps = c.decisions_per_episode
        self.n_window = c.samples_per_window
        d = self.drive
        self.substep = substep_model(d.spec.substep_disturbance) if d.spec.substep_disturbance else None
        self.dual = d.n_paths > 1
        limits = None
        if c.stroke_limit_nm is not None:  # every secondary actuator's command saturates at its stroke
            limits = {a.name: c.stroke_limit_nm / abs(a.dc_gain_nm) for a in d.actuators[1:]}
        self.loop = ServoLoop([d] * self.B, *self.compensator.stages, offtrack_limit_nm=1e3 * pitch,
                              streams=[None] * self.B, command_limits=limits)
        # a whole episode's draws at its first step, within PREFETCH_BYTES for the batch (em, sensor
        # noise, force and substep disturbance per sample: a huge batch of long episodes draws in parts)
        per_sample = 8 * (2 + 2 * d.N * d.R) * self.B
        parts = max(1, min(self.n_steps, PREFETCH_BYTES // (per_sample * self.n_interval)))
        self.loop.prefetch = self.n_interval * parts
        self._drives = {PlantVariation(): d}  # built drives by plant variation (a reset reuses the last 32)
        self.n_cases = c.plant_case_count
        self.offtrack_nm = c.offtrack_limit_tracks * pitch
        # observation layout
        names = ["pes_rms", "pes_peak", "pes_rms_window"]
        for f in self.harmonics_hz:
            names += [f"h{f:g}_amp", f"h{f:g}_cos", f"h{f:g}_sin"]
        names += [f"pes_band_{lo:g}_{hi:g}" for lo, hi in c.pes_bands_hz]
        names += [f"a_{g}" for g in self.gain_map.names]
        self.act_dim = self.gain_map.n
        names += ["t_since"] + (["seek_dist"] if self.seek else []) + (["plant_case"] if c.observe_case else [])
        self.obs_names = tuple(names)
        self.obs_dim = len(names)
        lo = np.zeros(self.obs_dim, dtype=np.float32)
        hi = np.zeros(self.obs_dim, dtype=np.float32)
        for i, nme in enumerate(names):
            lo[i], hi[i] = ((-1.0, 1.0) if nme.endswith(("_cos", "_sin")) or nme.startswith(("a_", "seek_dist"))
                            else (0.0, 2.0) if nme == "pes_peak" else (0.0, 1.0) if nme in ("t_since", "plant_case")
                            else _BAND_LOG_RANGE if nme.startswith("pes_band_") else (0.0, 50.0))
        self.obs_low, self.obs_high = lo, hi
        # harmonic estimator: complex exponentials against the disk angle (sector index)
        S = self.drive.spec.sectors
        harm_w = 2 * np.pi * np.asarray(self.harmonics_hz) * self.drive.Ts  # rad per sample
        sector = np.arange(S)
        # per harmonic, the cosine and sine of every window of n_window sectors ending anywhere on
        # the disk: row s (a view) holds sectors s, s+1, ... mod S, so a window starting at sector
        # s is one row (the tables repeated around the disk; no modulo over the batch each step)
        reps = -(-(S + self.n_window) // S)
        self._harm_windows = [tuple(sliding_window_view(np.tile(f(wk * sector), reps), self.n_window)
                                    for f in (np.cos, np.sin)) for wk in harm_w]
        self._S = S
        # band powers: a band's mean square = Σ over its bins of 2|X_k|² / (W Σ w²) (Hann window w)
        self._hann = sg.get_window("hann", self.n_window)
        f_bins = np.fft.rfftfreq(self.n_window, self.drive.Ts)
        self._band_bins = np.array([(f_bins >= lo - 1e-9) & (f_bins < hi - 1e-9) for lo, hi in c.pes_bands_hz],
                                   dtype=np.float64).reshape(len(c.pes_bands_hz), len(f_bins))
        self._band_bins *= np.where((f_bins > 0) & (f_bins < 0.5 / self.drive.Ts), 2.0, 1.0) / (
            self.n_window * np.sum(self._hann**2))
        self.reset_period_s = (c.revs_per_track / self.drive.spec.spindle_hz if self.seek
                               else c.episode_ms * 1e-3)
        # the loop's records a step reads: the compensator's error signal and the runout parts
        # info reports (the compiled loop skips the others)
        self._records = (*self.compensator.records_read, *INFO_RECORDS)
        self.guard_box = None  # (lo, hi) of the steady guard (EnvConfig.guard_ratio, guard_around), or None
        self.guarded = c.guard_ratio is not None
        if self.guarded:
            if self.compensator.frozen_addon(self.compensator.nominal_gains) is None:
                raise ValueError(f"guard_ratio: compensator {c.compensator!r} has no LTI add-on at frozen gains, so "
                                 "no certified box to guard (hdd-rro certify); use guard_ratio=None")
            n = len(self.compensator.nominal_gains)
            if np.ndim(c.guard_ratio) and len(c.guard_ratio) != n:  # a tuple (a list from a train.json)
                raise ValueError(f"guard_ratio: one ratio, or one per gain {list(self.gain_names)} ({n}), got "
                                 f"{c.guard_ratio!r}")
            self.guard_ratio = np.asarray(c.guard_ratio, dtype=np.float64)  # () or (n,): broadcast per gain
            if c.guard_around == "steady":
                g = self.steady_rule_gains()
                self.guard_box = (g / self.guard_ratio, g * self.guard_ratio)
        self._alloc()

    # ---- state ---------------------------------------------------------------------------------
    def _alloc(self) -> None:
        B, W = self.B, self.n_window
        # episode state: a member steps only between a successful reset and the end of its episode
        self.needs_reset = np.ones(B, dtype=bool)
        # what starts over with each episode (its fields read as the core's own, e.g. self.sum_y)
        self.episode = EpisodeState.new(B, window=W, bands=len(self.cfg.pes_bands_hz), act_dim=self.act_dim,
                                        gains=self._initial_gains())
        # the episode's plan: drawn at each reset (_plan_episode, _replay_episode)
        self.tracks = np.zeros(B, dtype=np.int64)
        self.streams: list[RunoutStream | None] = [None] * B
        self.seek_plan: list[list[tuple[int, int, int]]] = [[] for _ in range(B)]  # (step, new track, head)
        self.next_seek = np.full(B, -1, dtype=np.int64)  # the step of the next planned seek (-1: none)
        self.variation: list = [PlantVariation()] * B  # a PlantVariation, or one per actuator path
        self.case = np.zeros(B, dtype=np.int64)  # the episode's plant case (0: none)
        self.nrro_level = np.ones(B)
        self.head = np.zeros(B, dtype=np.int64)  # the head in use (field scenarios with head switches)
        self.head_plants: list[tuple] = [(PlantVariation(),)] * B  # the episode's plant of each head
        self.line_offset = np.zeros(B, dtype=np.int64)  # the zone's RRO line offset (harmonics)

    def _initial_gains(self) -> np.ndarray:
        comp = self.compensator
        return comp.initial_gains if comp.initial_gains is not None else comp.nominal_gains

    def error_signal(self, blk) -> np.ndarray:
        """The PES the servo regulates (B, n) (the compensator's: e.g. PES - a for an AFC injected
        at the reference)."""
        return self.compensator.error_signal(blk)

    def reset_member(self, i: int, seed: int, options: dict | None = None) -> np.ndarray:
        """Start episode ``i`` from ``seed``; ``options`` may fix ``track``, ``nrro_level``
        (× calibrated NRRO), ``variation`` (a PlantVariation or dict), ``track_sequence`` (seek),
        or ``draw_seed``: every draw of the episode but its noise (track, NRRO level, plant or
        case, seeks, the scenario's hidden draws and head switches) from that seed, the NRRO and
        sensor noise from ``seed`` — the same condition with fresh noise (common random numbers;
        ``draw_seed`` = ``seed`` is the plain reset, bit for bit)."""
        return self.reset_members([i], [seed], options)[0]

    @one_thread()  # a new plant, disk surface or disturbance realization is built here
    def reset_members(self, members, seeds, options: dict | list | None = None) -> np.ndarray:
        """Start episodes ``members`` from ``seeds`` (one each) with reset ``options`` (one dict
        for all, or one per member; :meth:`reset_member`) and return their observations in order.
        Members that replay the same seed with the same options (the grid points of a headroom
        batch, replays) share the episode's draws: its plan, runout table and plant are computed
        once, and their noise streams are twins, drawn once (``ServoLoop`` reuses a twin's draws);
        each member's episode is the one a single reset of it would give, bit for bit."""
        members = [int(i) for i in members]
        seeds = list(seeds)
        if len(seeds) != len(members):
            raise ValueError(f"give one seed per member: {len(members)} members, {len(seeds)} seeds")
        opts_list = list(options) if isinstance(options, list | tuple) else [options] * len(members)
        if len(opts_list) != len(members):
            raise ValueError(f"give one options dict per member: {len(members)} members, {len(opts_list)} dicts")
        rows = np.asarray(members, dtype=np.int64)
        self.needs_reset[rows] = True  # until their reset has succeeded
        first: dict = {}  # (seed, options) → the member that computed that episode
        for i, seed, opts in zip(members, seeds, opts_list):
            seed = check_seed(seed)
            key = (seed, _options_key(opts))
            if key[1] is not None and key in first:
                self._replay_episode(first[key], i)
            else:
                self._plan_episode(i, seed, opts)
                first[key] = i
        self.loop.reset(rows)
        self._restart(rows)
        self.compensator.reset(rows)
        self.needs_reset[rows] = False
        return self._obs(rows, np.zeros((len(rows), self.n_interval)))

    def _plan_episode(self, i: int, seed: int, options: dict | None) -> None:
        """Member ``i``'s episode from ``seed`` and ``options``: its draws, plant, plan of seeks
        and runout stream (the rest of its state is restarted by :meth:`_restart`)."""
        c = self.cfg
        if options is not None and not isinstance(options, dict):
            raise TypeError(f"reset options must be a dict, got {type(options).__name__}")
        opts = dict(options or {})
        unknown = set(opts) - {"track", "nrro_level", "variation", "track_sequence", "case", "draw_seed"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: track, nrro_level, "
                             "variation, track_sequence, case, draw_seed")
        draw_seed = opts.get("draw_seed", seed)
        if not (_is_int(draw_seed) and 0 <= draw_seed < 2**63):
            raise ValueError(f"option draw_seed must be an integer in [0, 2**63), got {draw_seed!r}")
        draw_seed = int(draw_seed)
        g = _episode_rng(draw_seed)
        track, level, var, stream_seed, case = self._episode_draws(g)
        if draw_seed != seed:  # the noise from the episode's own seed, drawn as it is without the option
            stream_seed = self._episode_draws(_episode_rng(seed))[3]
        heads: tuple = (var,)
        if self.field is not None:  # the scenario's hidden draws, from their own stream of the seed
            fd = scenarios.draw(self.field, draw_seed, drives.plant_cases(c.drive))
            if self.field.plant is not None or self.field.plant_cases:
                var, case, heads = fd.plants[0], fd.case, fd.plants
            if fd.nrro_level is not None:
                level = fd.nrro_level
        if "case" in opts:
            k = opts["case"]
            cases = drives.plant_cases(c.drive)
            if not (_is_int(k) and int(k) in cases):
                raise ValueError(f"option case must be one of the {c.drive} plant cases {cases or '(none)'}, got {k!r}")
            case = int(k)
        if case:
            if "variation" in opts:
                raise ValueError("give either option case or option variation, not both")
            var = self.drive.spec.variants[f"case{case}"]
        if "track" in opts:
            track = opts["track"]
            if not _is_int(track) or not 0 <= track < 10**8:
                raise ValueError(f"option track must be an integer in [0, 1e8), got {track!r}")
            track = int(track)
        if "nrro_level" in opts:
            level = opts["nrro_level"]
            if not (_is_real(level) and 0.0 <= level <= 10.0):
                raise ValueError(f"option nrro_level must be a real number in [0, 10], got {level!r}")
            level = float(level)
        if "variation" in opts:
            var = self._variation(opts["variation"])
        if "case" in opts or "variation" in opts:
            heads = (var,) * len(heads)
        if "track_sequence" in opts and not self.seek:
            raise ValueError("option track_sequence is for HDDTrackSeek-v0 only")
        plan: list[tuple[int, int, int]] = []
        if self.seek:
            seq = opts.get("track_sequence", c.track_sequence)
            if seq is not None:
                if not (isinstance(seq, list | tuple) and len(seq) >= 2 and all(_is_int(t) and t >= 0 for t in seq)):
                    raise ValueError(f"option track_sequence must be at least two integer tracks >= 0, got {seq!r}")
                seq = [int(t) for t in seq]
                track = seq[0]
                targets = seq[1:]
            else:
                targets, t = [], track
                for _ in range(c.seeks):
                    dist = int(g.integers(c.seek_tracks[0], c.seek_tracks[1] + 1)) * (1 if g.random() < 0.5 else -1)
                    t = t + dist if t + dist >= 0 else t - dist
                    targets.append(t)
            steps_per_track = max(1, int(round(self.reset_period_s / (self.n_interval * self.drive.Ts))))
            on = self._head_plan(draw_seed, len(targets))
            plan = [((k + 1) * steps_per_track, tr, h) for k, (tr, h) in enumerate(zip(targets, on))]
        self.seek_plan[i] = plan
        self.next_seek[i] = plan[0][0] if plan else -1
        self._use_plant(i, var)
        self.head_plants[i] = heads
        self.head[i] = 0
        self.case[i] = case
        self.nrro_level[i] = level
        if self.substep is not None:
            model = self.substep
            if self.field is not None and self.field.resonances_follow_case and case:
                model = scenarios.with_resonances_scaled(model, self.drive.spec.variants[f"case{case}"][0].freq)
            st = SubstepStream(self.drive, model, seed=stream_seed, level=level, track=track)
        else:
            st = RunoutStream(self.drive, self._surface(i, 0, track), self.nrro, seed=stream_seed, track=track,
                              nrro_level=level)
        self.streams[i] = st
        self.loop.set_stream(i, st)
        self.tracks[i] = track

    def _restart(self, rows: np.ndarray) -> None:
        """Restart the per-episode state of ``rows`` (:class:`EpisodeState`: every field that
        lives for one episode; the plan, plant and stream are :meth:`_plan_episode`'s)."""
        self.episode.restart(rows, action=-1.0 if self.cfg.action_mode == "absolute" else 0.0,
                             gains=self._initial_gains())

    def _replay_episode(self, src: int, i: int) -> None:
        """Member ``i`` replays member ``src``'s freshly planned episode (same seed and options):
        the same plant, plan and runout, and a twin of its noise stream."""
        self.seek_plan[i] = list(self.seek_plan[src])
        self.next_seek[i] = self.next_seek[src]
        self._use_plant(i, self.variation[src])
        self.head_plants[i] = self.head_plants[src]
        for a in (self.head, self.case, self.nrro_level, self.line_offset, self.tracks):
            a[i] = a[src]
        self.streams[i] = self.streams[src].twin()
        self.loop.set_stream(i, self.streams[i])

    def _episode_draws(self, g: np.random.Generator) -> tuple:
        """An episode's first draws from its stream ``g``, in this order: track, NRRO level, plant
        variation (if ``plant_variation`` > 0), the noise streams' seed, the plant case (if
        ``plant_cases``; drawn last, so the others stay as without cases). The seeks follow."""
        c = self.cfg
        track = int(g.integers(0, c.n_tracks))
        level = float(g.uniform(*c.nrro_level_range))
        pv = c.plant_variation
        var = (PlantVariation(*(1.0 + g.uniform(-pv, pv, 3))) if pv > 0 else PlantVariation())
        stream_seed = int(g.integers(0, 2**62))
        case = int(c.plant_cases[int(g.integers(0, len(c.plant_cases)))]) if c.plant_cases is not None else 0
        return track, level, var, stream_seed, case

    def _use_plant(self, i: int, var, switch: bool = False) -> None:
        """Give member ``i`` the drive of plant variation ``var`` (built once, the last 32 kept);
        ``switch``: in the middle of an episode (a head switch, ServoLoop.switch_drive)."""
        if isinstance(var, tuple) and all(v == PlantVariation() for v in var):
            var = PlantVariation()
        if self.loop.drives[i].variation != var:
            if var not in self._drives:
                if len(self._drives) >= 32:  # random variations are all different: keep the cache small
                    del self._drives[next(k for k in self._drives if k != PlantVariation())]
                self._drives[var] = load_drive(self.cfg.drive, var)
            (self.loop.switch_drive if switch else self.loop.set_drive)(i, self._drives[var])
        self.variation[i] = var

    def _surface(self, i: int, head: int, track: int) -> TrackRunout:
        """The RRO map under member ``i``'s ``head`` at ``track``: the head's own disk surface
        (surface seed disk_seed + head) with the field scenario's line offset of the track's zone."""
        surface = self.cfg.disk_seed + head
        zl = self.field.zone_lines if self.field is not None else None
        off = scenarios.zone_offset(zl, surface, track) if zl is not None else 0
        self.line_offset[i] = off
        key = (surface, off)
        if key not in self._surfaces:
            fr = self.drive.spec.spindle_hz
            lines = tuple((f + off * fr, a) if zl is not None and abs(f - zl.line_hz) < 1e-9 else (f, a)
                          for f, a in self._rro_spec.lines)
            self._surfaces[key] = runout.surface(self.drive, replace(self._rro_spec, lines=lines), surface)
        return self._surfaces[key]

    def _head_plan(self, seed: int, n_seeks: int) -> list[int]:
        """The head after each of the episode's seeks (all 0 without head switches): a switch with
        the scenario's probability, to another head uniformly, from its own stream of the seed."""
        hs = self.field.head_switches if self.field is not None else None
        if hs is None or hs.heads < 2:
            return [0] * n_seeks
        g = np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), 0x4845_4144])))  # "HEAD"
        out, h = [], 0
        for _ in range(n_seeks):
            if g.random() < hs.probability:
                h = (h + 1 + int(g.integers(0, hs.heads - 1))) % hs.heads
            out.append(h)
        return out

    def _variation(self, v) -> PlantVariation:
        """A reset's plant variation: a PlantVariation, a dict of its fields or the name of one of
        the preset's variants (e.g. fujimoto2005's "kp1.4-L")."""
        if isinstance(v, PlantVariation):
            return v
        if isinstance(v, str):
            variants = self.drive.spec.variants
            if v not in variants:
                raise ValueError(f"option variation {v!r} is not a variant of {self.cfg.drive}; "
                                 f"its variants: {list(variants) or 'none'}")
            return variants[v]
        if isinstance(v, dict):
            allowed = set(PlantVariation.__dataclass_fields__)
            if set(v) - allowed:
                raise ValueError(f"option variation: unknown field(s) {sorted(set(v) - allowed)}; allowed: "
                                 f"{sorted(allowed)}")
            bad = [k for k, x in v.items() if not _is_real(x)]
            if bad:
                raise ValueError(f"option variation: {bad[0]} must be a real number, got {v[bad[0]]!r}")
            return PlantVariation(**v)
        raise ValueError(f"option variation must be a PlantVariation, a dict of its fields or a variant name, "
                         f"got {type(v).__name__}")

    # ---- seeks ---------------------------------------------------------------------------------
    def _rigid_body(self) -> tuple[float, float, float]:
        """(g, a1, a0) of the nominal rigid-body model g/(s² + a1 s + a0) in nm per input unit:
        the preset's first plant section (e.g. Thum eq. 35, with its pivot spring a0)."""
        d = self.drive
        sec = d.plant_model.sections[0]
        g = d.plant_model.gain * d.plant_model.output_nm * sec.num[-1]
        a1, a0 = (sec.den[1], sec.den[2]) if len(sec.den) == 3 else (0.0, 0.0)
        return g, a1, a0

    def _seek_move(self, dist: int) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_seek_profile` of a move of ``dist`` tracks, computed once per distance (the
        members replaying an episode all make its moves; read-only arrays)."""
        hit = self._seek_moves.get(dist)
        if hit is None:
            if len(self._seek_moves) >= 1024:  # random distances: keep the cache bounded
                self._seek_moves.clear()
            hit = self._seek_moves[dist] = self._seek_profile(dist * self.pitch)
            for a in hit:
                a.setflags(write=False)
        return hit

    def _seek_profile(self, dist_nm: float) -> tuple[np.ndarray, np.ndarray]:
        """Minimum-jerk move r(t) = D(10s³ - 15s⁴ + 6s⁵), s = t/T, and its feedforward through the
        nominal rigid-body model: u = (r'' + a1 r' + a0 r)/g. Returned as the extra output
        disturbance -r at the PES rate (the target moves; the coordinates stay those of the
        episode's first track) and u at Tu. The static part a0·D/g stays on after the move as a
        bias (a pivot spring needs a holding current), see ``bias``."""
        d = self.drive
        g, a1, a0 = self._rigid_body()
        # seek_time_ms is for up to 10 tracks; longer moves keep the peak acceleration (T ∝ √D)
        T = self.cfg.seek_time_ms * 1e-3 * math.sqrt(max(abs(dist_nm) / self.pitch, 10.0) / 10.0)
        n = int(math.ceil(T / d.Ts))
        tu = np.arange(n * d.N * d.R) * d.Tc
        s = np.clip(tu / T, 0.0, 1.0)
        r = dist_nm * (10 * s**3 - 15 * s**4 + 6 * s**5)
        rd = dist_nm / T * (30 * s**2 - 60 * s**3 + 30 * s**4)
        rdd = dist_nm / T**2 * (60 * s - 180 * s**2 + 120 * s**3)
        u = (rdd + a1 * rd + a0 * r) / g
        return -r[:: d.N * d.R], u

    # ---- stepping ------------------------------------------------------------------------------
    def check_actions(self, actions) -> np.ndarray:
        """``actions`` as a (B, act_dim) float64 array, or ValueError: the shape must match
        exactly (no reshape or broadcast), the dtype be real (bool, complex, strings, objects
        refused), every value finite; with ``strict_actions`` within [-1, 1] (else clipped)."""
        shape = (self.B, self.act_dim)
        a = np.asarray(actions)
        if a.dtype.kind not in "fiu":
            raise ValueError(f"actions must be real numbers, got dtype {a.dtype}")
        if a.shape != shape:
            raise ValueError(f"actions must have shape {shape} (num_envs, action dim), got {a.shape}")
        a = a.astype(np.float64)
        if not np.all(np.isfinite(a)):
            bad = np.argwhere(~np.isfinite(a))[0]
            raise ValueError(f"action contains NaN or inf (env {bad[0]}, component {bad[1]}); "
                             f"actions must be finite, in [-1, 1]")
        if self.cfg.strict_actions and np.any(np.abs(a) > 1.0):
            bad = np.argwhere(np.abs(a) > 1.0)[0]
            raise ValueError(f"action {a[tuple(bad)]!r} (env {bad[0]}, component {bad[1]}) is outside [-1, 1] "
                             "(strict_actions=True; without it, it is clipped)")
        return a

    def check_ready(self, sel: np.ndarray) -> None:
        """``ResetNeeded`` naming the first of the members ``sel`` that needs a reset."""
        if np.any(self.needs_reset[sel]):
            i = int(sel[np.argmax(self.needs_reset[sel])])
            raise ResetNeeded(f"env {i} needs a reset before it can step (never reset, its reset failed, or its "
                              "episode ended: terminated or truncated)")

    def step(self, actions: np.ndarray, members: np.ndarray | None = None):
        """Advance the given members (default all) one decision interval with ``actions``
        (B, act_dim) in [-1, 1] (:meth:`check_actions`: out-of-box values clipped unless
        ``strict_actions``). Returns obs, reward, terminated, truncated (arrays over all B; rows of
        other members untouched and meaningless) and the interval's Block. A member that was never
        reset, whose reset failed or whose episode has ended raises ``ResetNeeded``."""
        a = np.clip(self.check_actions(actions), -1.0, 1.0)
        sel = np.arange(self.B) if members is None else np.asarray(members)
        self.check_ready(sel)
        self.action[sel] = a[sel]
        G = self.gains_for(self.action)
        if self.guarded:
            G = self._guarded(G, sel)
        self.gains_applied[sel] = G[sel]
        n, N = self.n_interval, self.drive.N * self.drive.R
        d = np.zeros((self.B, n))
        w = np.zeros((self.B, n * N))
        active = self.loop.active.copy()
        self.loop.active[:] = False
        self.loop.active[sel] = active[sel]
        moving = self._seek_inputs(sel, d, w) if self.seek else np.zeros(self.B, dtype=bool)
        blk = self.loop.run(n, hold=n, d=d, w=w, fine=self.dual, records=self._records,
                            **self.compensator.kernel_gains(G, sel, n))
        self.loop.active[:] = np.where(np.isin(np.arange(self.B), sel), self.loop.active, active)
        y = self.error_signal(blk)
        unstable = blk.fail_step >= 0
        # the off-track limit guards track following: not checked while a seek move is under way
        offtrack = np.any(np.abs(y) > self.offtrack_nm, axis=1) & ~moving
        ms = np.mean((y / self.pitch) ** 2, axis=1)
        reward = -self.cfg.reward_scale * ms
        terminated = unstable | offtrack
        reward = np.where(terminated, reward - self.cfg.termination_penalty, reward)
        self.step_count[sel] += 1
        self.since[sel] += n
        self.sum_y[sel] += y[sel].sum(axis=1)
        self.sum_y2[sel] += (y[sel] ** 2).sum(axis=1)
        self.count[sel] += n
        if self.dual:
            head = blk.fine[sel, :, 0]
            self.stroke_nm[sel] = np.max(np.abs(blk.fine[sel, :, 2:]), axis=(1, 2))
            self.head_sum[sel] += head.sum(axis=1)
            self.head_sum2[sel] += (head**2).sum(axis=1)
            self.head_count[sel] += head.shape[1]
        W = self.n_window
        if n >= W:
            self.window[sel] = y[sel, -W:]
        else:
            self.window[sel] = np.concatenate([self.window[sel, n:], y[sel]], axis=1)
        if len(self._band_bins):  # once the window holds only this track's PES
            full = sel[self.since[sel] >= W]
            x = self.window[full]
            X = np.fft.rfft((x - x.mean(axis=1, keepdims=True)) * self._hann, axis=1)  # as Welch: mean removed
            self.band_sum[full] += (X.real**2 + X.imag**2) @ self._band_bins.T
            self.band_count[full] += 1
        truncated = (self.step_count >= self.n_steps) & ~terminated
        self.needs_reset[sel] |= (terminated | truncated)[sel]
        if self.seek:
            self._start_due_seeks(sel)
        obs = self._obs(np.arange(self.B), y)
        self.last_block = blk
        self.last_unstable, self.last_offtrack = unstable, offtrack
        return obs, reward, terminated, truncated, blk

    def steady_rule_gains(self) -> np.ndarray:
        """The paper's rule's steady gains, at :meth:`steady_time_s` (the guard's centre, and
        ``hdd-rro certify``'s around="steady")."""
        dt = self.n_interval * self.drive.Ts
        return self.compensator.steady_rule_gains(dt, self.steady_time_s())

    def rule_schedule_gains(self) -> np.ndarray:
        """The paper's rule's gains (B, n) for every member's next interval (its time since arrival
        or its last seek): the centre of the guard with guard_around="schedule"."""
        comp = self.compensator
        return comp.rules[comp.spec.reference](self.interval_middle_s(), self.first_track(),
                                               self.n_interval * self.drive.Ts)

    def steady_time_s(self) -> float:
        """When the paper's rule counts as settled: 1 s after arrival (every schedule of the
        presets settles within tens of ms), or 100 decisions if longer."""
        return max(1.0, 100 * self.n_interval * self.drive.Ts)

    def _guarded(self, G: np.ndarray, sel: np.ndarray) -> np.ndarray:
        """``G`` projected into the guard's box and, with ``guard_step``, within ×guard_step of
        the gains in force (after an episode's first decision); counts the members ``sel`` whose
        gains moved."""
        if self.guard_box is not None:
            lo = np.broadcast_to(self.guard_box[0], G.shape).copy()
            hi = np.broadcast_to(self.guard_box[1], G.shape).copy()
        else:  # around the rule's schedule at this interval
            ref = self.rule_schedule_gains()
            lo, hi = ref / self.guard_ratio, ref * self.guard_ratio
        step = self.cfg.guard_step
        if step is not None:
            on = self.step_count > 0
            lo[on] = np.maximum(lo[on], self.gains_applied[on] / step)
            hi[on] = np.minimum(hi[on], self.gains_applied[on] * step)
        P = np.clip(G, lo, hi)
        moved = np.any(P != G, axis=1)
        self.projected[sel] += moved[sel]
        return P

    def gains_for(self, action: np.ndarray) -> np.ndarray:
        """Physical gains (B, n) of every member for ``action`` (B, act_dim) this interval, from
        the compensator (residual mode: relative to its rule at the middle of the interval,
        restarted at arrival and at each seek, on the first track or a later one)."""
        return self.compensator.decide(action, self.interval_middle_s(), self.first_track())

    def interval_middle_s(self) -> np.ndarray:
        """Each member's time since arrival (or its last seek) at the middle of its next interval (s)."""
        return self.since * self.drive.Ts + 0.5 * (self.n_interval * self.drive.Ts)

    def residual_reference(self) -> np.ndarray | None:
        """The rule's gains (B, n) that the next actions act around in residual mode (None in
        absolute mode): the first part of what an exported decision path reads beside the
        observation (:meth:`decision_reference`)."""
        return self.compensator.residual_reference(self.interval_middle_s(), self.first_track())

    def decision_reference(self) -> np.ndarray | None:
        """What an exported decision path reads beside the observation at the next decision (its
        ``ref``, (B, n) or (B, 2n)): the residual reference (residual mode), then, with a guard
        that follows the schedule, its centre (:meth:`rule_schedule_gains`); None when neither."""
        parts = [x for x in (self.residual_reference(),
                             self.rule_schedule_gains() if self.guarded and self.cfg.guard_around == "schedule"
                             else None) if x is not None]
        return np.concatenate(parts, axis=1) if parts else None

    def first_track(self) -> np.ndarray:
        """Whether each member is on its episode's first track (no seek yet; the observation's
        seek_dist is 0 there)."""
        return self.last_seek == 0 if self.seek else np.ones(self.B, dtype=bool)

    def _start_due_seeks(self, sel: np.ndarray) -> None:
        """Start the seeks planned for the next interval: the runout becomes the new track's and
        the move (if any) begins there, so the observation returned now already shows the seek
        (t_since = 0, its distance) and the next action is chosen for the first interval after it."""
        for i in sel[self.next_seek[sel] == self.step_count[sel]]:
            plan = self.seek_plan[i]
            _, new, head = plan.pop(0)
            self.next_seek[i] = plan[0][0] if plan else -1
            dist = new - int(self.tracks[i])
            self.tracks[i] = new
            if head != self.head[i]:  # a head switch: that head's plant and disk surface
                self.head[i] = head
                self._use_plant(i, self.head_plants[i][head], switch=True)
            if isinstance(self.streams[i], RunoutStream):
                self.streams[i].rro = self._surface(i, int(self.head[i]), new)
            self.streams[i].set_track(new)
            self.since[i] = 0
            self.band_sum[i] = 0.0
            self.band_count[i] = 0
            self.last_seek[i] = dist
            if self.cfg.seek_mode == "move":
                dr, u = self._seek_move(dist)
                self.profile[i] = (dr - self.offset_nm[i], u + self.bias[i])
                self.playing[i] = True
                self.offset_nm[i] += dist * self.pitch
                g, _, a0 = self._rigid_body()
                self.bias[i] = a0 * self.offset_nm[i] / g

    def _seek_inputs(self, sel: np.ndarray, d: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Fill the extra output disturbance (the moved target) and feedforward of members ``sel``
        for this interval; True for those whose seek move plays now."""
        n, N = self.n_interval, self.drive.N * self.drive.R
        d[sel] = -self.offset_nm[sel, None]
        w[sel] = self.bias[sel, None]
        moving = np.zeros(self.B, dtype=bool)
        for i in sel[self.playing[sel]]:
            dr, u = self.profile[i]
            m = min(n, len(dr))
            d[i, :m] = dr[:m]
            w[i, : m * N] = u[: m * N]
            self.profile[i] = (dr[m:], u[m * N:]) if len(dr) > m else None
            self.playing[i] = self.profile[i] is not None
            moving[i] = True
        return moving

    def _obs(self, rows: np.ndarray, yr: np.ndarray) -> np.ndarray:
        """Observations of ``rows`` given their last interval's PES ``yr`` (len(rows), n)."""
        c = self.cfg
        scale = c.pes_obs_scale_tracks * self.pitch
        o = np.zeros((len(rows), self.obs_dim), dtype=np.float64)
        o[:, 0] = np.sqrt(np.mean(yr**2, axis=1)) / scale
        o[:, 1] = np.max(np.abs(yr), axis=1) / self.offtrack_nm
        win = self.window[rows]
        o[:, 2] = np.sqrt(np.mean(win**2, axis=1)) / scale
        # harmonic phasors over the window, phase referred to the disk angle of each sample
        W = self.n_window
        start = (self.loop.sector[rows] - W) % self._S  # the window's first sample's sector
        j = 3
        for cos_w, sin_w in self._harm_windows:
            cc = 2.0 / W * (win * cos_w[start]).sum(axis=1)
            ss = 2.0 / W * (win * sin_w[start]).sum(axis=1)
            amp = np.hypot(cc, ss)
            o[:, j] = amp / scale
            safe = np.where(amp > 0, amp, 1.0)
            o[:, j + 1] = np.where(amp > 0, cc / safe, 1.0)
            o[:, j + 2] = np.where(amp > 0, ss / safe, 0.0)
            j += 3
        nb = len(self._band_bins)
        if nb:
            cnt = self.band_count[rows]
            ms = self.band_sum[rows] / np.maximum(cnt, 1)[:, None]
            with np.errstate(divide="ignore"):
                o[:, j: j + nb] = np.where(cnt[:, None] > 0, 0.5 * np.log10(ms / scale**2), _BAND_LOG_RANGE[0])
            j += nb
        o[:, j: j + self.act_dim] = self.action[rows]
        j += self.act_dim
        o[:, j] = self.since[rows] * self.drive.Ts / self.reset_period_s
        if self.seek:
            j += 1
            o[:, j] = self.last_seek[rows] / max(1, self.cfg.seek_tracks[1])
        if self.cfg.observe_case:
            o[:, j + 1] = self.case[rows] / max(1, self.n_cases)
        o = np.clip(o, self.obs_low, self.obs_high)
        return np.nan_to_num(o, nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32)

    # ---- info ----------------------------------------------------------------------------------
    @property
    def gain_names(self) -> tuple[str, ...]:
        """Names of the physical gains in action order."""
        return self.gain_map.names

    def sigma3_pct(self, i: int) -> float:
        """3σ of the PES so far in this episode, % of track pitch."""
        return self._sigma3(self.sum_y[i], self.sum_y2[i], self.count[i])

    def _sigma3(self, s: float, s2: float, n: int) -> float:
        if n == 0:
            return 0.0
        m = s / n
        return 300.0 * math.sqrt(max(s2 / n - m * m, 0.0)) / self.pitch

    def info(self, i: int, blk) -> dict:
        G = self.gains_applied[i].copy()
        return {
            "pes_nm": self.error_signal(blk)[i].copy(),
            "rro_nm": blk.rro[i].copy(),
            "nrro_nm": (blk.nrro_out[i] + blk.sensor[i]).copy(),
            "sigma3_pct_pitch": self.sigma3_pct(i),
            "gains": dict(zip(self.gain_names, G)),
            "unstable": bool(self.last_unstable[i]),
            "offtrack": bool(self.last_offtrack[i]),
            **({"projected_decisions": int(self.projected[i])} if self.guarded else {}),
            "track": int(self.tracks[i]),
            "t_s": float(self.step_count[i] * self.n_interval * self.drive.Ts),
            **({"case": int(self.case[i])} if self.n_cases else {}),
            **({"head": int(self.head[i]), "line_offset_harmonics": int(self.line_offset[i]),
                "nrro_level": float(self.nrro_level[i])} if self.field is not None else {}),
            **({"stroke_nm": float(self.stroke_nm[i]),
                "head_sigma3_pct_pitch": self._sigma3(self.head_sum[i], self.head_sum2[i], self.head_count[i])}
               if self.dual else {}),
        }


def _episode_field(name: str) -> property:
    return property(lambda self: getattr(self.episode, name), doc=f"``self.episode.{name}`` (:class:`EpisodeState`)")


for _name in EpisodeState.field_names():  # read-only: a field is restarted in place, never rebound
    setattr(BatchedCore, _name, _episode_field(_name))
