"""Reference policies: the papers' gain-scheduling rules behind SB3's ``predict`` interface, so
one evaluation harness scores them and learned agents on identical episodes."""

from .policies import ReferencePolicy, fixed_rule_policy, make_policy, policy_names

__all__ = ["ReferencePolicy", "fixed_rule_policy", "make_policy", "policy_names"]
