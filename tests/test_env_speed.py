"""The batched env path computes each episode exactly as a single env of its seed would: resets of
many members at once, members that replay a seed (sharing its draws), a whole episode's noise
drawn ahead, RRO tables kept per surface, the bench's figures drawn on workers."""

from __future__ import annotations

import numpy as np
import pytest

from hdd_rro_env.harnesses.evaluation import make_eval_env
from hdd_rro_env.simulation.loop import load_drive

CONFIGS = [("HDDTrackFollow-v0", {}), ("HDDTrackFollow-v0", {"scenario": "field"}),
           ("HDDTrackSeek-v0", {"scenario": "field"}),
           ("HDDTrackFollow-v0", {"drive": "ieej2022", "scenario": "field"})]


def _run(core, steps: int, actions: np.ndarray) -> list:
    out = []
    for k in range(steps):
        obs, r, te, tr, blk = core.step(actions[k])
        out.append((obs.copy(), r.copy(), te.copy(), core.error_signal(blk).copy(), core.gains_applied.copy()))
        if np.any(te | tr):
            break
    return out


@pytest.mark.parametrize("env_id,kw", CONFIGS, ids=["nominal", "field", "seek-field", "ieej2022"])
def test_a_batched_reset_with_replayed_seeds_gives_each_member_its_single_episode(env_id, kw):
    seeds = [11, 12, 11, 11, 13, 12]  # three members replay seed 11, two seed 12
    B = len(seeds)
    batch = make_eval_env(env_id, B, **kw)
    obs = batch.reset_members(range(B), seeds)
    core = batch.core
    steps = min(6, core.n_steps)
    acts = np.random.default_rng(0).uniform(-1, 1, (steps, B, core.act_dim))
    together = _run(core, steps, acts)
    for i, s in enumerate(seeds):
        one = make_eval_env(env_id, 1, **kw)
        assert np.array_equal(one.reset_member(0, s), obs[i])
        alone = _run(one.core, steps, acts[:, i:i + 1])
        assert len(alone) == len(together)
        for a, b in zip(alone, together):
            for x, y in zip(a, b):
                assert np.array_equal(x[0], y[i]), f"member {i} (seed {s}) differs from its single env"


def test_members_replaying_a_seed_draw_its_noise_once(monkeypatch):
    from hdd_rro_env.simulation.simulate import RunoutStream

    calls = []
    draw = RunoutStream.draw
    monkeypatch.setattr(RunoutStream, "draw", lambda self, n: calls.append(n) or draw(self, n))
    ep = make_eval_env("HDDTrackFollow-v0", 8)
    ep.reset_members(range(8), [5, 5, 5, 5, 6, 6, 6, 6])
    ep.core.step(np.zeros((8, ep.core.act_dim)))
    episode = ep.core.n_interval * ep.core.n_steps
    assert calls == [episode, episode]  # one whole episode per distinct seed, at the first step


def test_drawing_a_whole_episode_ahead_changes_no_number():
    from hdd_rro_env.simulation.simulate import RunoutStream, ServoLoop

    d = load_drive("thum2009")
    runs = []
    for prefetch in (None, 1000, 37):
        loop = ServoLoop([d, d], streams=[RunoutStream(d, seed=1, track=3), RunoutStream(d, seed=2, track=9)])
        loop.prefetch = prefetch
        blocks = [loop.run(n) for n in (20, 7, 300, 1, 55)]
        runs.append(np.concatenate([np.concatenate([b.y, b.nrro_out, b.sensor], axis=1) for b in blocks], axis=1))
    assert np.array_equal(runs[0], runs[1]) and np.array_equal(runs[0], runs[2])


def test_a_kept_rro_table_is_the_computed_one_and_read_only():
    from hdd_rro_env.simulation import runout

    d = load_drive("thum2009")
    surf = runout.surface(d, seed=4)
    assert runout.surface(d, seed=4) is surf  # one surface per drive spec, RRO spec and seed
    t = surf.table(1234)
    assert np.array_equal(t, surf._basis @ surf.coefficients(1234))
    assert surf.table(1234) is t
    with pytest.raises(ValueError):
        t[0] = 1.0


def test_an_autoreset_vector_env_resets_ended_members_in_one_call_as_single_resets():
    from hdd_rro_env.envs.vector import SB3VecEnv

    a = SB3VecEnv("HDDTrackFollow-v0", 3, seed=21)
    b = [SB3VecEnv("HDDTrackFollow-v0", 1, seed=21 + i) for i in range(3)]
    oa = a.reset()
    ob = [e.reset() for e in b]
    assert all(np.array_equal(oa[i], ob[i][0]) for i in range(3))
    act = np.zeros((3, a.action_space.shape[0]), np.float32)
    for _ in range(a.core.n_steps + 3):  # through an episode end and its autoreset
        oa, ra, da, _ = a.step(act)
        for i, e in enumerate(b):
            o, r, d, _ = e.step(act[i:i + 1])
            assert np.array_equal(o[0], oa[i]) and r[0] == ra[i] and d[0] == da[i]


@pytest.mark.parametrize("kind", ["runout", "substep"])
def test_twin_streams_drawn_once_give_what_independent_streams_of_the_seed_give(kind):
    from hdd_rro_env.data import ieej2022
    from hdd_rro_env.simulation.simulate import RunoutStream, ServoLoop
    from hdd_rro_env.simulation.substep_disturbance import SubstepStream

    if kind == "runout":
        d = load_drive("thum2009")
        make = lambda seed: RunoutStream(d, seed=seed, track=5)  # noqa: E731
    else:
        d = load_drive("ieej2022")
        make = lambda seed: SubstepStream(d, ieej2022.DISTURBANCES, seed=seed, level=0.8)  # noqa: E731
    first = make(3)
    twinned = ServoLoop([d] * 3, streams=[first, first.twin(), make(4)])
    apart = ServoLoop([d] * 3, streams=[make(3), make(3), make(4)])
    for loop in (twinned, apart):
        loop.prefetch = 37  # several refills, each a twin's draw reused
    for k, n in enumerate((20, 7, 90, 1, 55, 40, 60)):
        if k == 5:  # member 0 starts another episode: its twin draws on alone, from where it followed
            for loop in (twinned, apart):
                loop.set_stream(0, make(9))
        a, b = twinned.run(n, fine=kind == "substep"), apart.run(n, fine=kind == "substep")
        assert np.array_equal(a.y, b.y) and np.array_equal(a.u, b.u)


def _paper(label: str, **extra) -> dict:
    from hdd_rro_env.harnesses.bench import PAPER_GROUPS

    return {**next(g for g in PAPER_GROUPS if g.label == label).kwargs, **extra}


def _linear_peak(drive):
    """A 700 Hz resonator as a user's linear add-on (the first sub-filter of Thum et al.'s group
    filter at K = 1, ζ = 0.02)."""
    from hdd_rro_env.compensators import GroupFilter
    from hdd_rro_env.data.designs import THUM2009

    gf = GroupFilter.for_drive(drive, THUM2009)
    return GroupFilter(gf.freqs_hz[:1], gf.phis[:1], drive.Ts).discrete(np.ones(1), np.full(1, 0.02))


# every kernel slot, both plant forms (2×2 blocks: thum2009, ieej2022; rows: nishina2009, wu2007,
# perez2008), the dual-stage loop's command filters and fine records, and members that fail
LOOPS = {
    "group-filter": ("HDDTrackFollow-v0", {}),
    "failing": ("HDDTrackFollow-v0", {"offtrack_limit_tracks": 0.05}),
    "afc": ("HDDTrackFollow-v0", _paper("wu2007", compensator="afc-mfxlms-kalman")),
    "arc": ("HDDTrackFollow-v0", _paper("perez2008", compensator="arc-rls16")),
    "arc-afc": ("HDDTrackFollow-v0", _paper("perez2008", compensator="arc-cu1-afc")),
    "rptc": ("HDDTrackSeek-v0", _paper("nishina2009", compensator="rptc-relearn")),
    "linear": ("HDDTrackFollow-v0", {"compensator": "test-linear-peak"}),
    "dual-stage": ("HDDTrackFollow-v0", {"drive": "ieej2022", "scenario": "field"}),
}


@pytest.fixture
def linear_peak():
    from hdd_rro_env.compensators import linear_spec, registry

    registry.register(linear_spec("test-linear-peak", system=_linear_peak, gain_names=("g",),
                                  gain_ranges=((0.0, 0.75),), nominal_gains=(0.5,)))
    yield
    registry.unregister("test-linear-peak")


@pytest.mark.parametrize("loop", LOOPS)
def test_the_batch_innermost_loop_gives_the_member_by_member_numbers(loop, linear_peak, monkeypatch):
    """19 members: the tiled loop runs full vectors and a remainder; the same episodes with every
    member stepped one after another (kernel.run_loop) give the same numbers bit for bit."""
    _tiled_equals_member_by_member(loop, 19, monkeypatch)


@pytest.mark.parametrize("loop, B", [("group-filter", 1), ("group-filter", 3), ("dual-stage", 2),
                                     ("group-filter", 65)])
def test_narrow_and_split_tiles_give_the_member_by_member_numbers(loop, B, monkeypatch):
    """A tile of 1-3 members (narrower than a vector) and a batch cut into two tiles (65 members:
    32 and 33) give the member-by-member numbers bit for bit too."""
    _tiled_equals_member_by_member(loop, B, monkeypatch)


def test_a_layout_group_is_cut_into_the_fewest_tiles_of_nearly_equal_size(monkeypatch):
    from hdd_rro_env.simulation import kernel

    seen = []
    run_block = kernel.run_block
    monkeypatch.setattr(kernel, "run_block", lambda *a, **k: (seen.append(a[3:5]), run_block(*a, **k)))
    for B in (5, 64, 65, 130):
        batch = make_eval_env("HDDTrackFollow-v0", B)
        batch.reset_members(range(B), list(range(B)))
        batch.core.step(np.zeros((B, batch.core.act_dim)))
        plant, loop = seen[-1]
        members, starts = kernel._tiles(plant, loop.active, kernel.TILE)
        assert sorted(members) == list(range(B))
        assert list(np.diff(starts)) == {5: [5], 64: [64], 65: [32, 33], 130: [43, 43, 44]}[B]


def _tiled_equals_member_by_member(loop: str, B: int, monkeypatch) -> None:
    from hdd_rro_env.simulation import kernel

    env_id, kw = LOOPS[loop]
    seeds = [int(s) for s in np.random.default_rng(1).integers(0, 1000, B)]

    def episodes():
        batch = make_eval_env(env_id, B, **kw)
        batch.reset_members(range(B), seeds)
        steps = min(5, batch.core.n_steps)
        return _run(batch.core, steps, np.random.default_rng(0).uniform(-1, 1, (steps, B, batch.core.act_dim)))

    monkeypatch.setattr(kernel, "TILED_FROM", 1)  # every batch through run_tiled
    tiled = episodes()
    monkeypatch.setattr(kernel, "TILED_FROM", 10**9)  # every batch through run_loop
    one_by_one = episodes()
    assert len(tiled) == len(one_by_one)
    for a, b in zip(tiled, one_by_one):
        for x, y in zip(a, b):
            assert np.array_equal(x, y)
    if loop == "failing":
        assert any(np.any(step[2]) for step in tiled)  # some members ended off track


def test_one_member_gives_the_same_record_on_either_loop():
    """simulate(..., tiled=True) runs one member through the batch-innermost loop (the adaptive-
    repetitive tuning record does so where the environment's batch does): the member-by-member
    numbers bit for bit, over blocks that carry the state."""
    from hdd_rro_env.simulation.simulate import RunoutStream, simulate

    drive = load_drive("perez2008")
    a, b = (simulate(drive, 3 * drive.spec.sectors, RunoutStream(drive, seed=4), block=drive.spec.sectors,
                     tiled=tiled) for tiled in (True, False))
    assert np.array_equal(a.y, b.y) and np.array_equal(a.u, b.u) and np.array_equal(a.fail_step, b.fail_step)
