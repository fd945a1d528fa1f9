"""Add-on RRO compensators. Each exposes schedulable gains with physical ranges; who sets them
(a paper's rule or an agent) lives in ``baselines/`` and ``agents/``."""

from .group_filter import GroupFilter, GroupFilterDesign, SubFilterSchedule

__all__ = ["GroupFilter", "SubFilterSchedule", "GroupFilterDesign"]
