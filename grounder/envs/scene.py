"""ManiSkill3 tasks of the suite: VL-Think boards and RL4VLA plates on one table scene.

Each task is a :class:`mani_skill.envs.sapien_env.BaseEnv` registered with
``register_env``. Everything an episode can show (every concept board, every object and
receptacle of the split, every table appearance) is built once at load time; a reset
moves the episode's items into place and parks the rest far away. That keeps resets
cheap (no scene rebuild, no texture upload) and makes the scene a pure function of the
:class:`~grounder.envs.spec.EpisodeSpec`.

State is kept as batched tensors over ``num_envs`` so the code reads like ManiSkill's
own GPU-ready tasks; scene selection (which actor is the source) is per episode, so the
CPU backend runs one env per process, as ManiSkill's CPU simulation requires.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.actor import Actor
from mani_skill.utils.structs.pose import Pose
from mani_skill.utils.structs.types import SimConfig
from sapien.physx import PhysxMaterial

from grounder.envs import icons, objects
from grounder.envs.camera import CAMERA_NAME
from grounder.envs.expert import ScriptedExpert
from grounder.envs.robot import DECIMATED_PANDA_UID
from grounder.envs.spec import (
    BOARD_HALF,
    MAX_STEPS,
    TABLES,
    EpisodeSpec,
    episode_limit,  # noqa: F401  (re-exported: its old home)
    sample_spec,
)
from grounder.envs.tasks import STARTS, TASK_INFO

CAMERA_EYE = (0.36, 0.0, 0.52)
CAMERA_TARGET = (-0.06, 0.0, 0.0)
CAMERA_FOV = 0.85
CONTROL_FREQ = 10
SIM_FREQ = 100
TABLE_HALF = (0.55, 0.6, 0.02)
TABLE_CENTER = (-0.15, 0.0)
PARK_Z = -2.0  # parked items rest on a floor far below the table, out of view
BOARD_TEXTURE_PX = 96
CONSECUTIVE_GRASP_STEPS = 5  # a grasp held this long counts as a "consecutive grasp"
ROBOT_BASE = (-0.615, 0.0, 0.0)
# The hand starts raised and pulled back (not Panda's "rest" keyframe, whose hand hovers
# over the source), so the first frame shows the whole workspace unoccluded.
READY_QPOS = (0.0, -0.1, 0.0, -2.3, 0.0, 2.2, np.pi / 4, 0.04, 0.04)


def _board_texture(image: np.ndarray) -> sapien.render.RenderTexture2D:
    """Texture for ``add_box_visual``: SAPIEN maps a box with a 4x3 cube-map atlas whose
    row 1, column 1 cell lands on the +z (top) face, mirrored and turned a quarter as
    the camera sees it; the image is pre-transformed so icons appear upright (checked on
    rendered frames of asymmetric icons: P, i, wifi)."""
    s = image.shape[0]
    atlas = np.full((3 * s, 4 * s, 4), 255, np.uint8)
    atlas[..., :3] = (235, 235, 232)  # board edges: off-white
    atlas[s : 2 * s, s : 2 * s, :3] = np.rot90(image[::-1], k=-1)
    return sapien.render.RenderTexture2D(atlas, "R8G8B8A8Unorm")


class TabletopTaskEnv(BaseEnv):
    """Base of every suite task: table, third-person camera, Panda, success and grasp flags.

    Args:
        robot_uids: ``panda_decimated`` (default, fast CPU rendering) or ``panda``.
        split: ``train`` or ``test``; used when ``reset`` gets a seed but no spec.
        start: ``pick`` (default) or ``grasped``.
        camera_size: side of the square VLA camera image in pixels.
        human_render_size: side of the ``render()`` image for people.
    """

    SUPPORTED_ROBOTS = [DECIMATED_PANDA_UID, "panda"]
    SUPPORTED_REWARD_MODES = ["none", "sparse"]
    task_name: str = ""

    def __init__(
        self,
        *args: Any,
        robot_uids: str = DECIMATED_PANDA_UID,
        split: str = "train",
        start: str = "pick",
        camera_size: int = 128,
        human_render_size: int = 512,
        **kwargs: Any,
    ) -> None:
        if start not in STARTS:
            raise ValueError(f"unknown start {start!r}; choose one of {', '.join(STARTS)}")
        if not (16 <= int(camera_size) <= 2048):
            raise ValueError(f"camera_size must be in [16, 2048], got {camera_size!r}")
        self.split = split
        self.start = start
        self.camera_size = int(camera_size)
        self.human_render_size = int(human_render_size)
        self.episode_spec: EpisodeSpec | None = None
        kwargs.setdefault("reward_mode", "none")
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # ---- configuration -------------------------------------------------------------------
    @property
    def _default_sim_config(self) -> SimConfig:
        return SimConfig(sim_freq=SIM_FREQ, control_freq=CONTROL_FREQ, spacing=10)

    @property
    def _default_sensor_configs(self) -> list[CameraConfig]:
        pose = sapien_utils.look_at(eye=CAMERA_EYE, target=CAMERA_TARGET)
        size = self.camera_size
        return [CameraConfig(CAMERA_NAME, pose, size, size, CAMERA_FOV, 0.01, 10)]

    @property
    def _default_human_render_camera_configs(self) -> CameraConfig:
        pose = sapien_utils.look_at(eye=CAMERA_EYE, target=CAMERA_TARGET)
        size = self.human_render_size
        return CameraConfig("render_camera", pose, size, size, CAMERA_FOV, 0.01, 10)

    def _load_agent(self, options: dict) -> None:
        super()._load_agent(options, sapien.Pose(p=list(ROBOT_BASE)))

    def _load_lighting(self, options: dict) -> None:
        # Shadows off: shadow maps double the software rasteriser's work.
        self.scene.set_ambient_light([0.45, 0.45, 0.45])
        self.scene.add_directional_light([0.3, 0.2, -1.0], [1.6, 1.6, 1.6], shadow=False)
        self.scene.add_directional_light([-0.5, -0.3, -1.0], [0.5, 0.5, 0.5], shadow=False)

    # ---- scene ---------------------------------------------------------------------------
    def _load_scene(self, options: dict) -> None:
        self._park_slot = 0
        self.tables: dict[str, Actor] = {}
        self._table_home: dict[str, list[float]] = {}
        for name, rgb in TABLES:
            b = self.scene.create_actor_builder()
            b.add_box_visual(half_size=TABLE_HALF,
                             material=sapien.render.RenderMaterial(base_color=[*rgb, 1]))
            b.add_box_collision(half_size=TABLE_HALF,
                                material=PhysxMaterial(1.0, 1.0, 0.0))
            self._table_home[name] = self._park_pose(TABLE_HALF[2])
            b.initial_pose = sapien.Pose(p=self._table_home[name][:3])
            self.tables[name] = b.build_kinematic(name=f"table_{name.replace(' ', '_')}")
        floor = self.scene.create_actor_builder()
        floor.add_box_collision(half_size=[60, 60, 0.5])
        floor.initial_pose = sapien.Pose(p=[0, 0, PARK_Z - 0.5])
        floor.build_static(name="parking_floor")
        self._load_items()

    def _park_pose(self, height: float) -> list[float]:
        """A unique spot on the parking floor (out of the camera's view)."""
        self._park_slot += 1
        return [20.0 + 1.5 * (self._park_slot % 40), 1.5 * (self._park_slot // 40),
                PARK_Z + height + 0.01, 1.0, 0.0, 0.0, 0.0]

    def _load_items(self) -> None:
        raise NotImplementedError

    def _place(self, actor: Actor, xy: tuple[float, float], z: float, yaw: float = 0.0) -> None:
        q = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        pose = Pose.create_from_pq(
            torch.tensor([[xy[0], xy[1], z]], dtype=torch.float32),
            torch.tensor([q], dtype=torch.float32),
        )
        actor.set_pose(pose)
        if not actor.px_body_type == "kinematic" and not actor.px_body_type == "static":
            actor.set_linear_velocity(torch.zeros((1, 3)))
            actor.set_angular_velocity(torch.zeros((1, 3)))

    def _park(self, actor: Actor, home: list[float]) -> None:
        actor.set_pose(Pose.create_from_pq(torch.tensor([home[:3]]), torch.tensor([home[3:]])))
        if actor.px_body_type == "dynamic":
            actor.set_linear_velocity(torch.zeros((1, 3)))
            actor.set_angular_velocity(torch.zeros((1, 3)))

    # ---- episodes ------------------------------------------------------------------------
    def reset(self, seed: Any = None, options: dict | None = None):
        """Reset to the episode of ``options['spec']`` or, failing that, of ``seed``."""
        options = dict(options or {})
        spec = options.pop("spec", None)
        if spec is None:
            ep_seed = seed[0] if isinstance(seed, (list, tuple)) else seed
            if ep_seed is None:
                ep_seed = int(np.random.SeedSequence().generate_state(1)[0] % (2**31))
            spec = sample_spec(self.task_name, int(ep_seed), self.split, self.start)
        elif isinstance(spec, dict):
            spec = EpisodeSpec.from_dict(spec)
        if spec.task != self.task_name:
            raise ValueError(f"spec is for task {spec.task!r}, this env is {self.task_name!r}")
        if self.num_envs != 1:
            raise NotImplementedError("one episode spec per env: use num_envs=1 (CPU backend)")
        self.episode_spec = spec
        if seed is None:
            seed = spec.seed
        obs, info = super().reset(seed=seed, options=options)
        # ManiSkill's constructor resets before its action space exists; the grasp is set
        # up on every later reset.
        if spec.start == "grasped" and hasattr(self, "_orig_single_action_space"):
            obs, info = self._start_grasped()
        return obs, info

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        spec = self.episode_spec
        assert spec is not None
        for name, actor in self.tables.items():
            if name == spec.table:
                self._place(actor, TABLE_CENTER, -TABLE_HALF[2])
            else:
                self._park(actor, self._table_home[name])
        self._arrange(spec)
        self.agent.reset(torch.tensor(READY_QPOS, dtype=torch.float32).unsqueeze(0))
        self.agent.robot.set_pose(sapien.Pose(p=list(ROBOT_BASE)))
        zeros = torch.zeros(self.num_envs, device=self.device)
        self._success_any = zeros.bool()
        self._grasped_any = zeros.bool()
        self._grasp_run = zeros.int()
        self._max_grasp_run = zeros.int()
        self._wrong_any = zeros.bool()
        self._wrong_object_any = zeros.bool()

    def _arrange(self, spec: EpisodeSpec) -> None:
        raise NotImplementedError

    def _start_grasped(self):
        """Put the source between the closed fingers, lifted above its start spot."""
        ScriptedExpert(self).settle_grasped()
        return self.get_obs(), self.get_info()

    # ---- success -------------------------------------------------------------------------
    source: Actor
    target: Actor
    source_half: tuple[float, float, float]
    target_half: tuple[float, float, float]
    wrong_targets: list[tuple[Actor, tuple[float, float, float]]]
    distractor_objects: list[Actor]

    def _on(self, actor: Actor, half: tuple[float, float, float], target: Actor,
            t_half: tuple[float, float, float]) -> torch.Tensor:
        """VL-Think's success test: ``actor`` rests on ``target``.

        xy within the target's half size + 1 cm, above it, no more than 5 cm above its
        top once the half heights are removed, and in contact (force > 0.03 N).
        """
        p, q = actor.pose.p, target.pose.p
        dxy = torch.abs(p[:, :2] - q[:, :2])
        lim = torch.tensor(t_half[:2], device=p.device) + 0.01
        ok_xy = (dxy <= lim).all(dim=-1)
        dz = p[:, 2] - q[:, 2]
        ok_z = (dz > 0) & (dz - (half[2] + t_half[2]) <= 0.05)
        force = torch.linalg.norm(self.scene.get_pairwise_contact_forces(actor, target), dim=-1)
        return ok_xy & ok_z & (force > 0.03)

    def evaluate(self) -> dict[str, torch.Tensor]:
        success = self._on(self.source, self.source_half, self.target, self.target_half)
        wrong = torch.zeros_like(success)
        for actor, half in self.wrong_targets:
            wrong |= self._on(self.source, self.source_half, actor, half)
        grasped = self.agent.is_grasping(self.source)
        if hasattr(self, "_success_any"):
            self._success_any |= success
            self._grasped_any |= grasped
            self._grasp_run = torch.where(grasped, self._grasp_run + 1,
                                          torch.zeros_like(self._grasp_run))
            self._max_grasp_run = torch.maximum(self._max_grasp_run, self._grasp_run)
            self._wrong_any |= wrong
        moved_wrong = torch.zeros_like(success)
        for actor in self.distractor_objects:
            moved_wrong |= self.agent.is_grasping(actor)
        if hasattr(self, "_wrong_object_any"):
            self._wrong_object_any |= moved_wrong
        return {
            "success": success,
            "success_any": getattr(self, "_success_any", success),
            "is_grasped": grasped,
            "grasped_any": getattr(self, "_grasped_any", grasped),
            "consecutive_grasp": getattr(self, "_max_grasp_run", grasped.int())
            >= CONSECUTIVE_GRASP_STEPS,
            "on_wrong_target": wrong,
            "on_wrong_target_any": getattr(self, "_wrong_any", wrong),
            "grasped_wrong_object": getattr(self, "_wrong_object_any", moved_wrong),
        }

    def compute_sparse_reward(self, obs: Any, action: torch.Tensor, info: dict) -> torch.Tensor:
        """1 on success at this step, else 0."""
        return info["success"].float()

    def _get_obs_extra(self, info: dict) -> dict:
        return {"tcp_pose": self.agent.tcp.pose.raw_pose, "is_grasped": info["is_grasped"]}


def _plate_success_half(plate: objects.PlateSpec) -> tuple[float, float, float]:
    """Half extents for the success test of a receptacle whose origin is its bottom centre:
    the z entry is the height of the floor objects rest on, so the same test as for a
    centre-origin board measures the gap between the object and that floor."""
    return (plate.half_size[0], plate.half_size[1], plate.surface_height)


def _item_z(half: tuple[float, float, float]) -> float:
    return half[2] + 0.002


class VLThinkEnv(TabletopTaskEnv):
    """A carrot and three concept boards (left / center / right); put it on the named one."""

    def _load_items(self) -> None:
        carrot = objects.get_object("carrot")
        self.source = objects.build_object(self.scene, carrot, "source",
                                           initial_pose=sapien.Pose(p=self._park_pose(0.1)[:3]))
        self.source_half = carrot.half_size
        self.distractor_objects = []
        self.boards: dict[tuple[str, str], Actor] = {}
        self._board_home: dict[tuple[str, str], list[float]] = {}
        vocab = icons.concepts(self.task_name)
        colours = list(icons.COLOURS)[:8] if self.task_name == "shape" else [None]
        for concept in vocab:
            for colour in colours:
                key = (concept.name, colour or concept.colour)
                image = np.asarray(
                    icons.draw_concept(concept, size=BOARD_TEXTURE_PX, colour=colour)
                    .convert("RGB")
                )
                material = sapien.render.RenderMaterial(base_color=[1, 1, 1, 1])
                material.base_color_texture = _board_texture(image)
                material.roughness = 0.9
                b = self.scene.create_actor_builder()
                b.add_box_visual(half_size=BOARD_HALF, material=material)
                b.add_box_collision(half_size=BOARD_HALF, material=PhysxMaterial(1.0, 1.0, 0.0))
                home = self._park_pose(BOARD_HALF[2])
                b.initial_pose = sapien.Pose(p=home[:3])
                self.boards[key] = b.build_kinematic(name=f"board_{len(self.boards)}")
                self._board_home[key] = home

    def _arrange(self, spec: EpisodeSpec) -> None:
        used = {}
        for item in spec.items:
            if item.kind == "board":
                used[(item.name, item.colour)] = item
        for key, actor in self.boards.items():
            if key in used:
                item = used[key]
                self._place(actor, item.xy, BOARD_HALF[2], item.yaw)
            else:
                self._park(actor, self._board_home[key])
        t = spec.target
        self.target = self.boards[(t.name, t.colour)]
        self.target_half = BOARD_HALF
        self.wrong_targets = [
            (self.boards[(i.name, i.colour)], BOARD_HALF) for i in spec.distractors
        ]
        s = spec.source
        self._place(self.source, s.xy, _item_z(self.source_half), s.yaw)


class RL4VLAEnv(TabletopTaskEnv):
    """One or two objects and one or two receptacles; put the named object on the named plate."""

    def _load_items(self) -> None:
        pool = {o.name: o for o in objects.objects_for_split(self.split)}
        pool["pepper"] = objects.get_object("pepper")
        self.object_actors: dict[str, Actor] = {}
        self._object_home: dict[str, list[float]] = {}
        for name, spec in pool.items():
            home = self._park_pose(0.1)
            self.object_actors[name] = objects.build_object(
                self.scene, spec, f"obj_{len(self.object_actors)}",
                initial_pose=sapien.Pose(p=home[:3]),
            )
            self._object_home[name] = home
        self.plate_actors: dict[str, Actor] = {}
        self._plate_home: dict[str, list[float]] = {}
        for spec in objects.PLATES:
            home = self._park_pose(0.05)
            self.plate_actors[spec.name] = objects.build_plate(
                self.scene, spec, f"plate_{len(self.plate_actors)}",
                initial_pose=sapien.Pose(p=home[:3]),
            )
            self._plate_home[spec.name] = home

    def _arrange(self, spec: EpisodeSpec) -> None:
        placed_objects = {i.name: i for i in spec.items if i.kind == "object"}
        placed_plates = {i.name: i for i in spec.items if i.kind == "plate"}
        if spec.source.name not in self.object_actors:
            raise ValueError(
                f"object {spec.source.name!r} is not in this env's {self.split!r} split"
            )
        for name, actor in self.plate_actors.items():
            if name in placed_plates:
                item = placed_plates[name]
                self._place(actor, item.xy, 0.0,
                            item.yaw)
            else:
                self._park(actor, self._plate_home[name])
        for name, actor in self.object_actors.items():
            if name in placed_objects:
                item = placed_objects[name]
                half = objects.get_object(name).half_size
                self._place(actor, item.xy, _item_z(half), item.yaw)
            else:
                self._park(actor, self._object_home[name])
        self.source = self.object_actors[spec.source.name]
        self.source_half = objects.get_object(spec.source.name).half_size
        self.target = self.plate_actors[spec.target.name]
        self.target_half = _plate_success_half(objects.get_plate(spec.target.name))
        self.wrong_targets = [
            (self.plate_actors[i.name], _plate_success_half(objects.get_plate(i.name)))
            for i in spec.distractors if i.kind == "plate"
        ]
        self.distractor_objects = [
            self.object_actors[i.name] for i in spec.distractors if i.kind == "object"
        ]


def _register_all() -> None:
    for info in TASK_INFO.values():
        base = VLThinkEnv if info.family == "vl_think" else RL4VLAEnv
        cls = type(
            f"{base.__name__}_{info.name}", (base,),
            {"task_name": info.name,
             "__doc__": f"{info.name}: {base.__doc__} (benchmark id {info.benchmark_id})."},
        )
        register_env(info.env_id, max_episode_steps=MAX_STEPS["pick"])(cls)


_register_all()
