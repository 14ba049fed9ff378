"""The task suite: the paper's 8 Meta-World tasks plus any other MT1 task by name.

Horizons are in frames (environment steps, counted before action repeat, as ROT and the paper
count them): 125 for most tasks, 175 for bin-picking and button-press-topdown (appendix A.3).
"""

from __future__ import annotations

from dataclasses import dataclass

from priorzoo.errors import unknown

DEFAULT_HORIZON = 125
DEFAULT_CAMERA = "corner"


@dataclass(frozen=True)
class Task:
    name: str  # the paper's name, e.g. "drawer-open"
    env_id: str  # the Meta-World v3 id, e.g. "drawer-open-v3"
    horizon: int  # frames per episode
    camera: str
    paper: bool  # one of the paper's 8 tasks


# name -> (horizon, camera); cameras follow the ROT setup the paper uses (FACTS.md)
PAPER_TASKS: dict[str, tuple[int, str]] = {
    "bin-picking": (175, "corner"),
    "button-press-topdown": (175, "corner"),
    "door-open": (125, "corner3"),
    "door-unlock": (125, "corner"),
    "drawer-close": (125, "corner"),
    "drawer-open": (125, "corner"),
    "hammer": (125, "corner3"),
    "window-close": (125, "corner3"),
}


def _metaworld_names() -> list[str]:
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    return [name.removesuffix("-v3") for name in ALL_V3_ENVIRONMENTS]


def get_task(name: str) -> Task:
    """Resolve a task by its paper name or Meta-World name (with or without `-v3`)."""
    base = name.removesuffix("-v3")
    if base in PAPER_TASKS:
        horizon, camera = PAPER_TASKS[base]
        return Task(base, f"{base}-v3", horizon, camera, paper=True)
    names = _metaworld_names()
    if base not in names:
        raise unknown("task", name, names, listed_by="priorzoo tasks --all")
    return Task(base, f"{base}-v3", DEFAULT_HORIZON, DEFAULT_CAMERA, paper=False)


def list_tasks(paper_only: bool = False) -> list[Task]:
    names = list(PAPER_TASKS) if paper_only else sorted(set(PAPER_TASKS) | set(_metaworld_names()))
    return [get_task(n) for n in names]
