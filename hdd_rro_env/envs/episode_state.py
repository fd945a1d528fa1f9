"""Each member's state that lives for one episode, in one object: :meth:`EpisodeState.restart`
sets every field of the members given to its value at an episode's start, so a field added here
is restarted with the others (the episode's plan — track, plant, seeks, runout stream — is the
core's, drawn at each reset)."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

__all__ = ["EpisodeState"]


@dataclass
class EpisodeState:
    """Per-member arrays (first axis: the B members) that start over with each episode: zeros,
    except ``action`` (the action an episode starts from) and ``gains_applied`` (its initial
    gains), and ``profile`` (None)."""

    step_count: np.ndarray  # (B,) decisions taken
    since: np.ndarray  # (B,) samples since arrival or the last seek
    window: np.ndarray  # (B, W) the last W PES samples (nm), for the band observations
    band_sum: np.ndarray  # (B, bands) Σ band mean squares since arrival (nm²)
    band_count: np.ndarray  # (B,) windows summed in band_sum
    sum_y: np.ndarray  # (B,) Σ PES (nm), for the episode's 3σ
    sum_y2: np.ndarray  # (B,) Σ PES² (nm²)
    count: np.ndarray  # (B,) PES samples summed
    stroke_nm: np.ndarray  # (B,) max |secondary actuator output| over the last interval (nm)
    head_sum: np.ndarray  # (B,) Σ head position at the plant substeps (nm), for its 3σ
    head_sum2: np.ndarray  # (B,) Σ head position² (nm²)
    head_count: np.ndarray  # (B,) substeps summed
    last_seek: np.ndarray  # (B,) time of the last seek (s)
    offset_nm: np.ndarray  # (B,) accumulated target move since the episode's first track (nm)
    bias: np.ndarray  # (B,) holding feedforward for offset_nm (the primary input unit)
    projected: np.ndarray  # (B,) decisions the guard moved
    playing: np.ndarray  # (B,) bool: a seek profile is playing
    action: np.ndarray  # (B, act_dim) the last action
    gains_applied: np.ndarray  # (B, n) the physical gains in force (the compensator's gain order)
    profile: list  # per member: the seek profile's (d, w) left to play, or None

    @classmethod
    def new(cls, B: int, *, window: int, bands: int, act_dim: int, gains: np.ndarray) -> EpisodeState:
        """The state of ``B`` members (every one needing a reset before it steps)."""
        z = {f.name: np.zeros(B) for f in fields(cls)}
        z.update(step_count=np.zeros(B, dtype=np.int64), since=np.zeros(B, dtype=np.int64),
                 band_count=np.zeros(B, dtype=np.int64), count=np.zeros(B, dtype=np.int64),
                 head_count=np.zeros(B, dtype=np.int64), projected=np.zeros(B, dtype=np.int64),
                 playing=np.zeros(B, dtype=bool), window=np.zeros((B, window)), band_sum=np.zeros((B, bands)),
                 action=np.zeros((B, act_dim)), gains_applied=np.tile(gains, (B, 1)), profile=[None] * B)
        return cls(**z)

    def restart(self, rows: np.ndarray, *, action: float, gains: np.ndarray) -> None:
        """Start episodes for ``rows``: every field at its start value, ``action`` (every
        component) and ``gains`` (n,) for those two."""
        for f in fields(self):
            a = getattr(self, f.name)
            if isinstance(a, list):
                for i in rows:
                    a[i] = None
            else:
                a[rows] = 0
        self.action[rows] = action
        self.gains_applied[rows] = gains

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))
