"""The episodes a learned agent is scored on: the conditions it was trained for, on its paper
group's (or field group's) episodes. One function for the CLI, the export checks and the guarded
scores, above both benches in the layers (it reads their groups)."""

from __future__ import annotations

__all__ = ["trained_env"]


def trained_env(factory, scenario: str | None = None) -> tuple[str, dict]:
    """The env id and keywords of the episodes the agent of ``factory`` (:func:`load_agent`) is
    scored on: its paper group's episodes (the benchmark's disk, by its drive or compensator) or,
    on field episodes, its field group's, with every keyword it was trained with. ``scenario``
    replaces the one it was trained on (None: that one)."""
    from .bench import PAPER_GROUPS, group_for

    trained = dict(factory.env_kwargs)
    scenario = scenario or trained.get("scenario", "nominal")
    drive = factory.drive
    g = next((x for x in PAPER_GROUPS if x.kwargs.get("drive") == drive), None) if drive else \
        group_for(factory.compensator)
    kw = dict(g.kwargs) if g is not None else {}
    if scenario != "nominal":  # field episodes: as in the field bench of its group
        from .headroom import field_group

        kw = dict(field_group(g.label if g is not None else factory.env_id.split("-")[0][3:].lower()).kwargs)
    return factory.env_id, {**kw, **trained, "compensator": factory.compensator, "scenario": scenario}
