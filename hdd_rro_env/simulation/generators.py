"""A runout stream's random generators, copied for a twin as a snapshot of their states.

A twin (the same episode replayed by another batch member: a grid point of a headroom batch, a
replay) draws what its original draws; :class:`~hdd_rro_env.simulation.simulate.ServoLoop`
draws once per family of twins and the others only take the drawn generators' states. So a
twin keeps its generators as states and builds them only if it ever draws itself: deep-copying
fourteen generators per member took ~0.3 s of a 225-member IEEJ 2022 batch.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Generators"]


def _state(g):
    return g.get_state() if isinstance(g, np.random.RandomState) else g.bit_generator.state


def _restored(state):
    if isinstance(state, tuple):  # a legacy RandomState's
        g = np.random.RandomState(0)
        g.set_state(state)
        return g
    bg = getattr(np.random, state["bit_generator"])(0)
    bg.state = state
    return np.random.Generator(bg)


class Generators:
    """Generators (``np.random.Generator`` or legacy ``RandomState``), in order; or, for a copy,
    their states until :meth:`get` first needs them."""

    __slots__ = ("_gens", "_states")

    def __init__(self, gens) -> None:
        self._gens: list | None = list(gens)
        self._states: list | None = None

    def get(self) -> list:
        """The generators (built from the states on first use)."""
        if self._gens is None:
            self._gens, self._states = [_restored(s) for s in self._states], None
        return self._gens

    def states(self) -> list:
        """Snapshots of the generators' states (fresh objects; never modified afterwards)."""
        return list(self._states) if self._gens is None else [_state(g) for g in self._gens]

    def copy(self) -> Generators:
        """Generators in the same states, independent of these."""
        t = Generators(())
        t._gens, t._states = None, self.states()
        return t

    def take_states(self, other: Generators) -> None:
        """Put these generators in ``other``'s states (a twin that drew what this one would)."""
        self._gens, self._states = None, other.states()
