"""Reference policies: the papers' gain-scheduling rules behind SB3's ``predict`` interface, so
one evaluation harness scores them and learned agents on identical episodes."""

from .policies import ReferencePolicy, make_policy, policy_names

__all__ = ["ReferencePolicy", "make_policy", "policy_names"]
