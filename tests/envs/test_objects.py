"""Tests for the procedural PutOnPlateInScene25 object/receptacle library.

Fast tests check the spec tables and the generated geometry; the slow test builds every
object and receptacle in a CPU ManiSkill scene, lets physics settle for ~1 s and checks that
each object rests upright on the table (and on a receptacle) at its nominal height.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")

from grounder.envs import objects as O  # noqa: E402

TRAIN_IDS = range(16)
TEST_IDS = range(16, 25)


# ------------------------------------------------------------------------------------
# Fast: spec tables
# ------------------------------------------------------------------------------------
def test_counts_and_split() -> None:
    assert len(O.OBJECTS) == 25
    assert len(O.PLATES) == 17
    assert [O.OBJECTS[i].split for i in TRAIN_IDS] == ["train"] * 16
    assert [O.OBJECTS[i].split for i in TEST_IDS] == ["test"] * 9
    assert len(O.objects_for_split("train")) == 16
    assert len(O.objects_for_split("test")) == 9
    for name in ("pepper", "potato", "champagne glass"):
        assert O.get_object(name).split == "test"


def test_unique_names_and_descriptions() -> None:
    names = [s.name for s in O.OBJECTS]
    assert len(set(names)) == len(names)
    plate_names = [p.name for p in O.PLATES]
    assert len(set(plate_names)) == len(plate_names)
    assert not set(names) & set(plate_names)
    # Descriptions are used as name-free referring expressions, so they must be unique
    # and must not leak the name.
    descs = [s.description for s in O.OBJECTS]
    assert len(set(descs)) == len(descs)
    for s in O.OBJECTS:
        if s.name != s.colour:  # 'orange' is both
            assert s.name not in s.description, s.name
        assert s.colour in s.description or s.name in ("champagne glass",), s.name
    assert len({(s.colour, s.shape) for s in O.OBJECTS}) == len(O.OBJECTS)
    assert len({p.colour for p in O.PLATES}) >= 8


@pytest.mark.parametrize("spec", O.OBJECTS, ids=lambda s: s.name)
def test_object_spec_physical_limits(spec: O.ObjectSpec) -> None:
    hx, hy, hz = spec.half_size
    assert spec.split in ("train", "test")
    assert 0 < spec.grasp_width <= O.MAX_GRASP_WIDTH
    assert spec.grasp_width <= 2 * hy + 1e-9
    assert 2 * hz >= 0.02, "too flat for a top-down grasp"
    assert 0.03 <= spec.mass <= 0.2
    assert hx >= hy - 1e-9, "long horizontal axis must be x"


def test_lookup_errors_list_names() -> None:
    assert O.get_object("carrot").colour == "orange"
    assert O.get_plate("blue plate").colour == "blue"
    with pytest.raises(ValueError, match="carrot"):
        O.get_object("spaceship")
    with pytest.raises(ValueError, match="blue plate"):
        O.get_plate("spaceship")
    with pytest.raises(ValueError):
        O.objects_for_split("val")


# ------------------------------------------------------------------------------------
# Fast: geometry (no simulator)
# ------------------------------------------------------------------------------------
@pytest.mark.parametrize("spec", O.OBJECTS, ids=lambda s: s.name)
def test_object_geometry_matches_spec(spec: O.ObjectSpec) -> None:
    g = O.object_geometry(spec)
    np.testing.assert_allclose(g.bounds[0], -np.asarray(spec.half_size), atol=1e-6)
    np.testing.assert_allclose(g.bounds[1], spec.half_size, atol=1e-6)
    assert g.collisions and g.visuals
    assert g.collision_volume > 0
    assert g.triangles <= 1500, "keep the CPU rasteriser fast"
    for path, *_ in g.visuals:
        assert os.path.exists(path)


@pytest.mark.parametrize("spec", O.PLATES, ids=lambda s: s.name)
def test_plate_geometry_matches_spec(spec: O.PlateSpec) -> None:
    g = O.plate_geometry(spec)
    hx, hy, hz = spec.half_size
    np.testing.assert_allclose(g.bounds[0], (-hx, -hy, 0.0), atol=1e-6)
    np.testing.assert_allclose(g.bounds[1], (hx, hy, 2 * hz), atol=1e-6)
    assert 0 < spec.surface_height <= 2 * hz
    assert g.triangles <= 800


# ------------------------------------------------------------------------------------
# Slow: simulate and render
# ------------------------------------------------------------------------------------
SPACING = 0.16
TABLE_HALF = (0.6, 0.6, 0.02)


def _grid_xy(i: int, n: int, spacing: float = SPACING, cols: int = 5) -> tuple[float, float]:
    rows = (n + cols - 1) // cols
    r, c = divmod(i, cols)
    return ((rows - 1) / 2 - r) * spacing, (c - (cols - 1) / 2) * spacing


def make_showcase_env(
    with_plates: bool = True, render_size: int = 512, cam_eye=None, cam_target=None
):
    """A CPU env with a table (top at z=0), all objects and optionally all receptacles.

    Objects lie on a 5x5 grid around the origin; receptacles on a grid centred at y=+1.5 m,
    each carrying a tomato.  The (parked) robot is far away.  Returns the env after reset.
    """
    import sapien
    from mani_skill.envs.sapien_env import BaseEnv
    from mani_skill.sensors.camera import CameraConfig
    from mani_skill.utils import sapien_utils
    from mani_skill.utils.structs.types import SimConfig

    eye = cam_eye if cam_eye is not None else [0.75, 0.0, 0.75]
    target = cam_target if cam_target is not None else [0.0, 0.0, 0.0]

    class ShowcaseEnv(BaseEnv):
        SUPPORTED_ROBOTS = ["panda"]

        def __init__(self, **kwargs):
            # This ManiSkill build needs an agent for state/obs bookkeeping, so park a fixed
            # Panda far outside the camera view.
            super().__init__(robot_uids="panda", **kwargs)

        @property
        def _default_sim_config(self):
            return SimConfig(sim_freq=500, control_freq=5)

        @property
        def _default_sensor_configs(self):
            return []

        @property
        def _default_human_render_camera_configs(self):
            pose = sapien_utils.look_at(eye=eye, target=target)
            return CameraConfig("render_camera", pose, render_size, render_size, 0.9, 0.01, 10)

        def _load_agent(self, options: dict):
            super()._load_agent(options, sapien.Pose(p=[-4.0, 0.0, 0.0]))

        def _load_scene(self, options: dict):
            b = self.scene.create_actor_builder()
            b.add_box_collision(half_size=[3 * TABLE_HALF[0], 6 * TABLE_HALF[1], TABLE_HALF[2]])
            b.add_box_visual(
                half_size=[3 * TABLE_HALF[0], 6 * TABLE_HALF[1], TABLE_HALF[2]],
                material=sapien.render.RenderMaterial(base_color=[0.55, 0.5, 0.45, 1]),
            )
            b.initial_pose = sapien.Pose(p=[0, 0, -TABLE_HALF[2]])
            self.table = b.build_static(name="table")
            self.objs = {}
            for i, spec in enumerate(O.OBJECTS):
                x, y = _grid_xy(i, len(O.OBJECTS))
                pose = sapien.Pose(p=[x, y, spec.half_size[2] + 0.002])
                self.objs[spec.name] = O.build_object(
                    self.scene, spec, f"obj_{i}", initial_pose=pose
                )
            self.plates, self.plate_items = {}, {}
            if with_plates:
                tomato = O.get_object("tomato")
                for i, spec in enumerate(O.PLATES):
                    x, y = _grid_xy(i, len(O.PLATES), spacing=0.24)
                    pose = sapien.Pose(p=[x, y + 1.5, 0.0])
                    self.plates[spec.name] = O.build_plate(
                        self.scene, spec, f"plate_{i}", initial_pose=pose
                    )
                    item_pose = sapien.Pose(
                        p=[x, y + 1.5, spec.surface_height + tomato.half_size[2] + 0.002]
                    )
                    self.plate_items[spec.name] = O.build_object(
                        self.scene, tomato, f"on_plate_{i}", initial_pose=item_pose
                    )

        def _initialize_episode(self, env_idx, options: dict):
            pass  # initial poses come from the builders

        def evaluate(self):
            return {}

        def _get_obs_extra(self, info: dict):
            return {}

    env = ShowcaseEnv(
        obs_mode="none",
        render_mode="rgb_array",
        sim_backend="cpu",
        render_backend="cpu",
    )
    env.reset(seed=0)
    return env


def settle(env, seconds: float = 1.0) -> None:
    """Step the physics scene directly (there is no robot to act)."""
    n = int(seconds * env.sim_freq)
    for _ in range(n):
        env.scene.step()


def _world_height(half_size, q_wxyz: np.ndarray) -> float:
    """z extent of the rotated spec bbox (equals 2*hz iff the object is still upright)."""
    from transforms3d.quaternions import quat2mat

    corners = (
        np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half_size
    )
    z = corners @ quat2mat(q_wxyz).T
    return float(z[:, 2].max() - z[:, 2].min())


@pytest.mark.slow
def test_objects_rest_stably_on_table_and_plates() -> None:
    env = make_showcase_env(with_plates=True, render_size=128)
    try:
        settle(env, 1.0)
        problems = []
        for spec in O.OBJECTS:
            a = env.objs[spec.name]
            p = a.pose.p[0].numpy()
            q = a.pose.q[0].numpy()
            lin = float(np.linalg.norm(a.linear_velocity[0].numpy()))
            ang = float(np.linalg.norm(a.angular_velocity[0].numpy()))
            mass = float(a.mass[0])
            x0, y0 = _grid_xy(O.OBJECTS.index(spec), len(O.OBJECTS))
            if lin > 5e-3 or ang > 5e-2:
                problems.append(f"{spec.name}: moving lin={lin:.4f} ang={ang:.4f}")
            if abs(p[2] - spec.half_size[2]) > 2.5e-3:
                problems.append(f"{spec.name}: z={p[2]:.4f} expected {spec.half_size[2]:.4f}")
            if np.hypot(p[0] - x0, p[1] - y0) > 0.01:
                problems.append(f"{spec.name}: drifted {np.hypot(p[0] - x0, p[1] - y0):.3f} m")
            if abs(_world_height(spec.half_size, q) - 2 * spec.half_size[2]) > 3e-3:
                problems.append(
                    f"{spec.name}: tipped over (bbox height {_world_height(spec.half_size, q):.4f})"
                )
            if abs(mass - spec.mass) > 0.1 * spec.mass:
                problems.append(f"{spec.name}: mass {mass:.3f} != {spec.mass:.3f}")
        tomato = O.get_object("tomato")
        for spec in O.PLATES:
            p = env.plate_items[spec.name].pose.p[0].numpy()
            expected = spec.surface_height + tomato.half_size[2]
            if abs(p[2] - expected) > 3e-3:
                problems.append(f"tomato on {spec.name}: z={p[2]:.4f} expected {expected:.4f}")
        assert not problems, "\n".join(problems)

        img = env.render()
        img = img[0].cpu().numpy() if hasattr(img, "cpu") else np.asarray(img)[0]
        assert img.shape == (128, 128, 3) and img.std() > 5
    finally:
        env.close()
