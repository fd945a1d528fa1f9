"""The episodes a policy is scored on. A reference policy of a compensator: its paper group's
episodes (or, under a field scenario, its field group's) — :func:`reference_env`, for
``hdd-rro evaluate --policy`` and ``evaluation.evaluate(policy=...)`` alike. A learned agent: the
conditions it was trained for, on the same groups' episodes — :func:`trained_env`, for the CLI,
the export checks and the guarded scores. Above both benches in the layers (it reads their
groups)."""

from __future__ import annotations

__all__ = ["paper_group", "reference_env", "trained_env"]


def paper_group(compensator: str, label: str | None = None):
    """The nominal bench group (:class:`~hdd_rro_env.harnesses.bench.PaperGroup`) whose episodes a
    compensator runs on: the group ``label`` (ValueError when there is none of that name, or it
    has no such compensator) or its spec's home group; None: the env's defaults (Thum's group
    filter, a user's compensator without a group). The one lookup for the CLI, training and
    evaluation."""
    from .bench import PAPER_GROUPS, group_for

    if label is None:
        return group_for(compensator)
    g = next((x for x in PAPER_GROUPS if x.label == label), None)
    if g is None:
        raise ValueError(f"unknown group {label!r}; groups: {[x.label for x in PAPER_GROUPS]}")
    if compensator not in {c for c, _ in g.entries}:
        raise ValueError(f"group {label!r} has no compensator {compensator!r}; its compensators: "
                         f"{sorted({c for c, _ in g.entries})}")
    return g


def reference_env(env_id: str | None, compensator: str = "group-filter",
                  scenario: str = "nominal") -> tuple[str, dict]:
    """The env id and keywords the reference policies of ``compensator`` are scored on: its paper
    group's episodes (the drive, runout and episode length the paper's numbers come from; a
    compensator without a group, such as Thum's group filter or a user's, on the env's defaults)
    or, under a field ``scenario``, the field group's of that env and drive (``hdd-rro bench
    --scenario field``) in absolute action mode (a rule sets physical gains). ``env_id`` None: the
    group's (default HDDTrackFollow-v0); ValueError when it names another than the group's."""
    from .headroom import FIELD_GROUPS

    g = paper_group(compensator)
    if g is not None and env_id is not None and g.env_id != env_id:
        raise ValueError(f"compensator {compensator!r} runs on {g.env_id} (its paper's episodes); "
                         f"pass --env {g.env_id}")
    env_id = env_id or (g.env_id if g is not None else "HDDTrackFollow-v0")
    kw = dict(g.kwargs) if g is not None else {}
    if scenario != "nominal":
        drive = kw.get("drive", "thum2009")
        f = next((x for x in FIELD_GROUPS if x.scenario == scenario and x.env_id == env_id
                  and x.kwargs.get("drive", "thum2009") == drive), None)
        if f is not None:
            kw = {**f.kwargs, "action_mode": "absolute"}
    return env_id, {**kw, "compensator": compensator, "scenario": scenario}


def trained_env(factory, scenario: str | None = None) -> tuple[str, dict]:
    """The env id and keywords of the episodes the agent of ``factory`` (:func:`load_agent`) is
    scored on: its paper group's episodes (the benchmark's disk, by its drive or compensator) or,
    on field episodes, its field group's, with every keyword it was trained with. ``scenario``
    replaces the one it was trained on (None: that one)."""
    from .bench import PAPER_GROUPS

    trained = dict(factory.env_kwargs)
    scenario = scenario or trained.get("scenario", "nominal")
    drive = factory.drive
    g = next((x for x in PAPER_GROUPS if x.kwargs.get("drive") == drive), None) if drive else \
        paper_group(factory.compensator)
    kw = dict(g.kwargs) if g is not None else {}
    if scenario != "nominal":  # field episodes: as in the field bench of its group
        from .headroom import field_group

        kw = dict(field_group(g.label if g is not None else factory.env_id.split("-")[0][3:].lower()).kwargs)
    return factory.env_id, {**kw, **trained, "compensator": factory.compensator, "scenario": scenario}
