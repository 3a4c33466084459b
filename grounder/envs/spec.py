"""Episode specs: (task, seed, split, start) -> the exact scene and its ground truth.

A spec is decoded from the seed without touching the simulator, so the evaluator can
build oracle commands, probing can read labels and the rollout engine can cache by
spec, all before (or without) running an episode. The env consumes the spec verbatim,
which is what makes an episode reproducible from its spec alone.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from grounder.envs import icons, objects
from grounder.envs.tasks import POSITIONS, RL4VLA_TEMPLATES, SPLITS, STARTS, task_info

# World layout (metres). The third-person camera looks along -x from in front of the
# table, so image-left is world -y; positions are named as the camera (and the VLA) sees.
SLOT_Y: dict[str, float] = {"left": -0.16, "center": 0.0, "right": 0.16}
BOARD_X = 0.02
BOARD_HALF = (0.055, 0.055, 0.003)  # VL-Think's 11 x 11 x 0.6 cm boards
SOURCE_X = -0.16
SOURCE_Y_RANGE = 0.10
PLATE_X = 0.03
RL4VLA_OBJECT_Y = {"left": -0.10, "right": 0.10}
RL4VLA_PLATE_Y = {"left": -0.13, "right": 0.13}
JITTER = 0.015
YAW_JITTER = 0.25  # rad; the expert re-aligns its grasp to the object's yaw
# Control steps an episode may run from each start (the env's TimeLimit; the grasped start
# skips the approach, descent and grasp).
MAX_STEPS: dict[str, int] = {"pick": 60, "grasped": 35}

TABLES: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("light wood", (0.72, 0.58, 0.42)),
    ("dark wood", (0.42, 0.30, 0.22)),
    ("grey", (0.55, 0.56, 0.58)),
    ("beige", (0.83, 0.78, 0.66)),
    ("slate", (0.30, 0.34, 0.38)),
    ("sage", (0.55, 0.62, 0.52)),
)


@dataclass(frozen=True)
class SceneItem:
    """One thing on the table: a board, a receptacle or an object.

    ``role`` is ``target``, ``distractor`` (a non-target board or plate), ``source`` or
    ``distractor_object``; ``position`` is ``left``/``center``/``right`` as the camera
    sees it; ``xy`` and ``yaw`` are its exact pose on the table.
    """

    role: str
    kind: str  # 'board', 'plate' or 'object'
    name: str
    position: str
    colour: str
    shape: str
    description: str
    xy: tuple[float, float]
    yaw: float = 0.0


@dataclass(frozen=True)
class EpisodeSpec:
    """Everything that defines an episode and its ground truth.

    Attributes:
        task: suite task name.
        seed: episode seed; with task and split it decodes everything below.
        split: ``train`` or ``test`` (RL4VLA: object set and phrasing; VL-Think: an
            independent stream of scenes).
        start: ``pick`` (full pick-and-place) or ``grasped`` (source starts in the gripper).
        instruction: the benchmark's raw instruction.
        source: the object to move.
        target: the board or receptacle to put it on.
        items: every board, plate and object in the scene (source and target included).
        table: name of the table appearance.
    """

    task: str
    seed: int
    split: str
    start: str
    instruction: str
    source: SceneItem
    target: SceneItem
    items: tuple[SceneItem, ...]
    table: str
    family: str = field(default="")

    @property
    def target_position(self) -> str:
        """Where the target is, as the camera sees it."""
        return self.target.position

    @property
    def distractors(self) -> tuple[SceneItem, ...]:
        """Items that are neither the source nor the target."""
        return tuple(i for i in self.items if i.role not in ("source", "target"))

    @property
    def episode_id(self) -> str:
        """Stable short id of (task, split, start, seed), used by caches and logs."""
        return f"{self.task}/{self.split}/{self.start}/{self.seed}"

    def to_dict(self) -> dict:
        """A JSON-ready dict (``from_dict`` inverts it)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> EpisodeSpec:
        """Rebuild a spec from :meth:`to_dict` output (e.g. a JSONL log record)."""
        def item(d: dict) -> SceneItem:
            return SceneItem(**{**d, "xy": tuple(d["xy"])})

        return cls(
            **{
                **data,
                "source": item(data["source"]),
                "target": item(data["target"]),
                "items": tuple(item(d) for d in data["items"]),
            }
        )

    def with_target(self, item: SceneItem) -> EpisodeSpec:
        """The same scene with ``item`` (a board or receptacle of it) as the target: roles
        swapped, the instruction a plain description of the new goal (the benchmark's
        instruction named the old one). A counterfactual episode: it keeps the seed, so
        its ``episode_id`` is the original's (its ``fingerprint`` differs)."""
        if item not in self.items or item.kind == "object":
            raise ValueError(f"{item.name!r} is not a board or receptacle of this scene")
        return self._recast("target", item,
                            f"put the {self.source.name} on the {item.description}")

    def with_source(self, item: SceneItem) -> EpisodeSpec:
        """The same scene with ``item`` (an object of it) as the one to move: roles swapped,
        the instruction naming the new source (as :meth:`with_target`, a counterfactual
        episode with the original's seed and ``episode_id``)."""
        if item not in self.items or item.kind != "object":
            raise ValueError(f"{item.name!r} is not an object of this scene")
        return self._recast("source", item,
                            f"put the {item.name} on the {self.target.description}")

    def _recast(self, role: str, item: SceneItem, instruction: str) -> EpisodeSpec:
        """``item`` takes ``role`` (``source`` / ``target``, also the field's name); the
        item that had it becomes a distractor."""
        current = getattr(self, role)
        if item == current:
            return self
        new, old = replace(item, role=role), replace(current, role="distractor")
        items = tuple(new if i == item else old if i == current else i for i in self.items)
        return replace(self, **{role: new}, items=items, instruction=instruction)

    def fingerprint(self) -> str:
        """A content hash; two specs with equal fingerprints build identical scenes."""
        blob = json.dumps(self.to_dict(), sort_keys=True).encode()
        return hashlib.sha1(blob).hexdigest()[:16]


def episode_limit(env: Any, start: str) -> int:
    """Control steps an episode of ``env`` may run (its TimeLimit, else the suite's)."""
    limit = getattr(env, "_max_episode_steps", None)
    return int(limit) if limit else MAX_STEPS[start]


def _rng(task: str, split: str, seed: int) -> np.random.Generator:
    # Hash the task name so streams of different tasks are independent but stable
    # across Python processes (hash() is salted per process).
    task_key = int.from_bytes(hashlib.sha1(task.encode()).digest()[:4], "little")
    return np.random.default_rng([task_key, SPLITS.index(split), int(seed)])


def _jitter(rng: np.random.Generator, scale: float = JITTER) -> float:
    return float(rng.uniform(-scale, scale))


def sample_spec(task: str, seed: int, split: str = "train", start: str = "pick") -> EpisodeSpec:
    """Decode the episode of ``(task, seed, split, start)``.

    Raises:
        ValueError: on an unknown task, split or start, or a negative seed.
    """
    info = task_info(task)
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")
    if start not in STARTS:
        raise ValueError(f"unknown start {start!r}; choose one of {', '.join(STARTS)}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    rng = _rng(info.name, split, int(seed))
    table = TABLES[int(rng.integers(len(TABLES)))][0]
    if info.family == "vl_think":
        source, target, items, instruction = _vl_think_scene(info.name, rng)
    else:
        source, target, items, instruction = _rl4vla_scene(info.name, split, rng)
    return EpisodeSpec(
        task=info.name, seed=int(seed), split=split, start=start, instruction=instruction,
        source=source, target=target, items=items, table=table, family=info.family,
    )


def _carrot_item(rng: np.random.Generator) -> SceneItem:
    carrot = objects.get_object("carrot")
    y = float(rng.uniform(-SOURCE_Y_RANGE, SOURCE_Y_RANGE))
    position = "left" if y < -0.035 else "right" if y > 0.035 else "center"
    return SceneItem(
        role="source", kind="object", name=carrot.name, position=position,
        colour=carrot.colour, shape=carrot.shape, description=carrot.description,
        xy=(SOURCE_X + _jitter(rng), y), yaw=_jitter(rng, YAW_JITTER),
    )


def _vl_think_scene(task: str, rng: np.random.Generator):
    vocab = icons.concepts(task)
    picks = rng.choice(len(vocab), size=3, replace=False)
    target_slot = int(rng.integers(3))
    colour_names = list(icons.COLOURS)[:8]
    source = _carrot_item(rng)
    boards = []
    for slot, idx in enumerate(picks):
        concept = vocab[int(idx)]
        colour = concept.colour
        if task == "shape":
            # Shapes come in any of the 8 colours, so colour alone never names the target.
            colour = colour_names[int(rng.integers(len(colour_names)))]
        description = concept.description if concept.colour else f"{colour} {concept.description}"
        position = POSITIONS[slot]
        boards.append(
            SceneItem(
                role="target" if slot == target_slot else "distractor", kind="board",
                name=concept.name, position=position, colour=colour, shape=concept.shape,
                description=description,
                xy=(BOARD_X + _jitter(rng), SLOT_Y[position] + _jitter(rng)),
                yaw=_jitter(rng, 0.1),
            )
        )
    target = boards[target_slot]
    instruction = task_info(task).template.format(target=target.name)
    return source, target, (source, *boards), instruction


def _object_item(spec: objects.ObjectSpec, role: str, position: str, xy, yaw) -> SceneItem:
    return SceneItem(
        role=role, kind="object", name=spec.name, position=position, colour=spec.colour,
        shape=spec.shape, description=spec.description, xy=xy, yaw=yaw,
    )


def _plate_item(spec: objects.PlateSpec, role: str, position: str, xy) -> SceneItem:
    return SceneItem(
        role=role, kind="plate", name=spec.name, position=position, colour=spec.colour,
        shape="round", description=spec.description, xy=xy,
    )


def _rl4vla_scene(task: str, split: str, rng: np.random.Generator):
    pool = objects.objects_for_split(split)
    plates = objects.PLATES
    if task == "pepper":
        src_spec = objects.get_object("pepper")
    else:
        src_spec = pool[int(rng.integers(len(pool)))]
    items: list[SceneItem] = []
    if task == "multi_carrot":
        others = [o for o in pool if o.name != src_spec.name]
        dis_spec = others[int(rng.integers(len(others)))]
        src_pos = ("left", "right")[int(rng.integers(2))]
        dis_pos = "right" if src_pos == "left" else "left"
        source = _object_item(
            src_spec, "source", src_pos,
            (SOURCE_X + _jitter(rng), RL4VLA_OBJECT_Y[src_pos] + _jitter(rng)),
            _jitter(rng, YAW_JITTER),
        )
        items.append(
            _object_item(
                dis_spec, "distractor_object", dis_pos,
                (SOURCE_X + _jitter(rng), RL4VLA_OBJECT_Y[dis_pos] + _jitter(rng)),
                _jitter(rng, YAW_JITTER),
            )
        )
        plate_spec = plates[int(rng.integers(len(plates)))]
        target = _plate_item(plate_spec, "target", "center", (PLATE_X + _jitter(rng), _jitter(rng)))
    else:
        y = float(rng.uniform(-SOURCE_Y_RANGE, SOURCE_Y_RANGE))
        position = "left" if y < -0.035 else "right" if y > 0.035 else "center"
        source = _object_item(src_spec, "source", position, (SOURCE_X + _jitter(rng), y),
                              _jitter(rng, YAW_JITTER))
        if task == "multi_plate":
            a, b = rng.choice(len(plates), size=2, replace=False)
            tgt_pos = ("left", "right")[int(rng.integers(2))]
            dis_pos = "right" if tgt_pos == "left" else "left"
            target = _plate_item(plates[int(a)], "target", tgt_pos,
                                 (PLATE_X + _jitter(rng), RL4VLA_PLATE_Y[tgt_pos] + _jitter(rng)))
            items.append(
                _plate_item(plates[int(b)], "distractor", dis_pos,
                            (PLATE_X + _jitter(rng), RL4VLA_PLATE_Y[dis_pos] + _jitter(rng)))
            )
        else:
            plate_spec = plates[int(rng.integers(len(plates)))]
            target = _plate_item(plate_spec, "target", "center",
                                 (PLATE_X + _jitter(rng), _jitter(rng)))
    # Train uses the benchmark template; test draws RL4VLA-style unseen phrasings.
    if split == "train":
        template = RL4VLA_TEMPLATES[0]
    else:
        template = RL4VLA_TEMPLATES[1 + int(rng.integers(len(RL4VLA_TEMPLATES) - 1))]
    instruction = template.format(object=source.name, target=target.name)
    return source, target, (source, target, *items), instruction
