"""The task catalogue: names every CLI accepts, their families, env ids and templates.

One home for task names. Everything that takes ``--task``/``--tasks`` resolves through
:func:`resolve_tasks`, so an unknown name fails the same way everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass

from grounder.names import expand_names

# One row per task, by family: (name, env id registered with ManiSkill, the original
# benchmark's env id, the benchmark's instruction template); row order is task order.
# fmt: off
_TASK_ROWS: dict[str, tuple[tuple[str, str, str, str], ...]] = {
    "vl_think": (
        ("arrow", "VLG-PutOnArrow-v1", "PutOnArrowSignInSceneMulti-v1", "put carrot on arrow {target} sign"),
        ("color", "VLG-PutOnColor-v1", "PutOnColorInSceneMulti-v1", "put carrot on {target}"),
        ("laundry", "VLG-PutOnLaundry-v1", "PutOnLaundryIconInSceneMulti-v1", "put carrot on {target} icon"),
        ("public_info", "VLG-PutOnPublicInfo-v1", "PutOnPublicInfoSignInSceneMulti-v1", "put carrot on {target} sign"),
        ("shape", "VLG-PutOnShape-v1", "PutOnShapeInSceneMultiColor-v1", "put carrot on {target}"),
        ("traffic", "VLG-PutOnTraffic-v1", "PutOnSignTrafficInSceneMulti-v1", "put carrot on {target} sign"),
        ("weather", "VLG-PutOnWeather-v1", "PutOnWeatherIconInSceneMulti-v1", "put carrot on {target} icon"),
    ),
    "rl4vla": (
        ("multi_carrot", "VLG-PutOnPlateMultiCarrot-v1", "PutOnPlateInScene25MultiCarrot-v1", "put {object} on {target}"),
        ("multi_plate", "VLG-PutOnPlateMultiPlate-v1", "PutOnPlateInScene25MultiPlate-v1", "put {object} on {target}"),
        ("pepper", "VLG-PutOnPlatePepper-v1", "PutOnPlateInScene25Main-v3", "put {object} on {target}"),
    ),
}
# fmt: on

GROUPS: dict[str, tuple[str, ...]] = {
    family: tuple(row[0] for row in rows) for family, rows in _TASK_ROWS.items()}
VL_THINK: tuple[str, ...] = GROUPS["vl_think"]
RL4VLA: tuple[str, ...] = GROUPS["rl4vla"]
TASKS: tuple[str, ...] = VL_THINK + RL4VLA

POSITIONS = ("left", "center", "right")
FAMILY_DEFAULT_START: dict[str, str] = {"vl_think": "grasped", "rl4vla": "pick"}
SPLITS = ("train", "test")
STARTS = ("pick", "grasped")


@dataclass(frozen=True)
class TaskInfo:
    """Static facts about one task of the suite.

    Attributes:
        name: the suite's task name (``public_info``).
        family: ``vl_think`` or ``rl4vla``.
        env_id: the id registered with ManiSkill's ``register_env``.
        benchmark_id: the env id of the original benchmark (BlindVLA / RL4VLA fork).
        template: the benchmark's instruction template; ``{target}`` is the concept or
            receptacle name, ``{object}`` the source object's name.
    """

    name: str
    family: str
    env_id: str
    benchmark_id: str
    template: str

    @property
    def default_start(self) -> str:
        """The start episodes of this task use unless told otherwise: ``grasped`` for
        VL-Think (the carrot in the gripper: the task is choosing the board), ``pick`` for
        RL4VLA (the full pick-and-place)."""
        return FAMILY_DEFAULT_START[self.family]


TASK_INFO: dict[str, TaskInfo] = {
    name: TaskInfo(name, family, env_id, benchmark_id, template)
    for family, rows in _TASK_ROWS.items()
    for name, env_id, benchmark_id, template in rows
}

# RL4VLA's Instruct variant evaluates unseen phrasings: template 0 trains, the rest test.
RL4VLA_TEMPLATES: tuple[str, ...] = (
    "put {object} on {target}",
    "place the {object} on the {target}",
    "move the {object} onto the {target}",
    "pick up the {object} and put it on the {target}",
    "set the {object} down on the {target}",
    "can you put the {object} on the {target}",
    "transfer the {object} to the {target}",
    "grab the {object} and place it onto the {target}",
    "the {object} goes on the {target}",
    "please put the {object} onto the {target}",
    "lay the {object} on the {target}",
    "drop the {object} on the {target}",
    "relocate the {object} to the {target}",
    "I want the {object} on the {target}",
    "position the {object} on top of the {target}",
    "get the {object} onto the {target}",
    "take the {object} and leave it on the {target}",
)


class UnknownTaskError(ValueError):
    """A task or group name that the suite does not define."""


def resolve_tasks(spec: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """Expand comma-separated task names and groups (``vl_think``, ``rl4vla``) in order.

    Raises:
        UnknownTaskError: with one line listing the known tasks and groups.
    """
    def members(name: str) -> tuple[str, ...]:
        names = GROUPS.get(name, (name,))
        if any(n not in TASK_INFO for n in names):
            raise UnknownTaskError(
                f"unknown task {name!r}; known tasks: {', '.join(TASKS)}; "
                f"groups: {', '.join(GROUPS)}"
            )
        return names

    out = expand_names(spec, members)
    if not out:
        raise UnknownTaskError(f"no task given; known tasks: {', '.join(TASKS)}")
    return tuple(out)


def task_info(name: str) -> TaskInfo:
    """The :class:`TaskInfo` of one task name (raises :class:`UnknownTaskError`)."""
    return TASK_INFO[resolve_tasks(name)[0]] if name not in TASK_INFO else TASK_INFO[name]
