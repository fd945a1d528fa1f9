"""Reference policies: the papers' gain-scheduling rules behind SB3's ``predict`` interface, so
one evaluation harness scores them and learned agents on identical episodes."""

from .policies import POLICIES, NoCompensation, ReferencePolicy, ThumLTI, ThumLTV, make_policy

__all__ = ["POLICIES", "ReferencePolicy", "NoCompensation", "ThumLTV", "ThumLTI", "make_policy"]
