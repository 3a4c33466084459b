"""Tests for the decimated-visual Panda agent (grounder.envs.robot)."""

from __future__ import annotations

import filecmp
import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import pytest

os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")

robot = pytest.importorskip("grounder.envs.robot")


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Point VLA_GROUNDER_CACHE at a fresh dir for this module (generation takes ~10 s)."""
    root = tmp_path_factory.mktemp("vla_grounder_cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(robot.CACHE_ENV_VAR, str(root))
        yield root


@pytest.fixture(scope="module")
def urdf(cache_dir: Path) -> Path:
    """The generated decimated URDF."""
    return robot.ensure_decimated_panda(0.1)


def _meshes(urdf_path: Path, kind: str) -> list[tuple[str, ET.Element]]:
    """(link name, <mesh>) for every ``kind`` ("visual"/"collision") mesh element."""
    out = []
    for link in ET.parse(urdf_path).getroot().iter("link"):
        for elem in link.findall(kind):
            mesh = elem.find("geometry/mesh")
            if mesh is not None:
                out.append((link.attrib["name"], mesh))
    return out


def _resolve(urdf_path: Path, mesh: ET.Element) -> Path:
    return (urdf_path.parent / mesh.attrib["filename"]).resolve()


def _faces_and_colours(path: Path) -> tuple[int, set[tuple[int, ...]]]:
    import trimesh

    scene = trimesh.load(path, force="scene")
    faces = sum(len(g.faces) for g in scene.geometry.values())
    colours = {
        tuple(int(c) for c in g.visual.material.baseColorFactor) for g in scene.geometry.values()
    }
    return faces, colours


SOURCE_URDF = robot.SOURCE_PANDA_DIR / robot.SOURCE_URDF_NAME


def test_registration_is_lazy(tmp_path: Path) -> None:
    """Importing registers the agent but generates nothing."""
    code = (
        "import grounder.envs.robot as r, os;"
        "from mani_skill.agents.registration import REGISTERED_AGENTS as A;"
        "assert A[r.DECIMATED_PANDA_UID].agent_cls is r.PandaDecimated;"
        "assert not os.listdir(os.environ['VLA_GROUNDER_CACHE'])"
    )
    env = {**os.environ, robot.CACHE_ENV_VAR: str(tmp_path)}
    subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=120)


def test_urdf_generated(urdf: Path, cache_dir: Path) -> None:
    """URDF lives in the cache dir and references decimated .glb visuals that exist."""
    assert urdf.is_file()
    assert urdf.parent == cache_dir / "panda_decimated_0.1"
    assert robot.ensure_decimated_panda(0.1) == urdf  # idempotent
    assert robot.PandaDecimated.urdf_path == str(urdf)
    visuals = _meshes(urdf, "visual")
    assert len(visuals) == len(_meshes(SOURCE_URDF, "visual"))
    for _, mesh in visuals:
        path = _resolve(urdf, mesh)
        assert path.is_file() and path.suffix == ".glb"
        assert cache_dir in path.parents
    assert (urdf.parent / "panda_v2.srdf").is_file()


def test_visual_faces_reduced_colours_kept(urdf: Path) -> None:
    """Far fewer visual faces; every file keeps its set of material colours."""
    before = after = 0
    for (link, src), (link2, dst) in zip(_meshes(SOURCE_URDF, "visual"), _meshes(urdf, "visual")):
        assert link == link2
        n_src, c_src = _faces_and_colours(_resolve(SOURCE_URDF, src))
        n_dst, c_dst = _faces_and_colours(_resolve(urdf, dst))
        assert c_dst == c_src, link
        before += n_src
        after += n_dst
    ratio = after / before
    # Budget starts at 10% per sub-mesh and is raised only where error exceeds 2 mm.
    assert 0.05 < ratio < 0.3, ratio
    manifest = json.loads((urdf.parent / "manifest.json").read_text())
    assert manifest["ratio"] == 0.1


def test_collision_unchanged(urdf: Path) -> None:
    """Collision elements are identical and point at the wheel's (byte-identical) meshes."""
    src_links = {lk.attrib["name"]: lk for lk in ET.parse(SOURCE_URDF).getroot().iter("link")}
    dst_links = {lk.attrib["name"]: lk for lk in ET.parse(urdf).getroot().iter("link")}
    assert src_links.keys() == dst_links.keys()
    for name, src_link in src_links.items():
        src_cols = src_link.findall("collision")
        dst_cols = dst_links[name].findall("collision")
        assert len(src_cols) == len(dst_cols), name
        for s, d in zip(src_cols, dst_cols):
            s_mesh, d_mesh = s.find("geometry/mesh"), d.find("geometry/mesh")
            if s_mesh is None:
                assert ET.tostring(s) == ET.tostring(d)  # primitive shapes copied verbatim
                continue
            s_path, d_path = _resolve(SOURCE_URDF, s_mesh), _resolve(urdf, d_mesh)
            assert s_path == d_path and filecmp.cmp(s_path, d_path, shallow=False)
            for tag in ("origin", "geometry/mesh"):
                se, de = s.find(tag), d.find(tag)
                assert (se is None) == (de is None)
                if se is not None:
                    keys = set(se.attrib) - {"filename"}
                    assert {k: se.attrib[k] for k in keys} == {k: de.attrib[k] for k in keys}


def test_concurrent_build_loser_keeps_winner(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A second builder finding the dir already renamed into place discards its own copy."""
    calls: list[Path] = []

    def fake_generate(dst: Path, ratio: float) -> None:
        calls.append(dst)
        (dst / robot.SOURCE_URDF_NAME).write_text(f"<robot name='{len(calls)}'/>")
        (dst / "manifest.json").write_text(json.dumps(robot._expected_manifest(ratio)))

    monkeypatch.setattr(robot, "_generate", fake_generate)
    out = tmp_path / "panda_decimated_0.5"
    robot._build_atomically(out, 0.5)
    robot._build_atomically(out, 0.5)  # simulates the race loser
    assert len(calls) == 2
    assert "name='1'" in (out / robot.SOURCE_URDF_NAME).read_text()
    assert [p.name for p in tmp_path.iterdir()] == [out.name]  # no tmp dirs left behind


def test_bad_ratio() -> None:
    """Ratios outside (0, 1] are rejected."""
    for bad in (0.0, -0.1, 1.5):
        with pytest.raises(ValueError):
            robot.ensure_decimated_panda(bad)


@pytest.mark.slow
def test_suite_task_renders_with_decimated_panda(urdf: Path) -> None:
    """A suite task loads the decimated Panda from the cache and renders a real frame."""
    import numpy as np

    from grounder.envs import make_env

    env = make_env("color", robot=robot.DECIMATED_PANDA_UID)
    try:
        obs, _ = env.reset(seed=0)
        agent = env.unwrapped.agent
        assert isinstance(agent, robot.PandaDecimated)
        assert agent.urdf_path == str(urdf)
        obs, *_ = env.step(np.zeros(7, np.float32))
        rgb = obs["sensor_data"]["3rd_view_camera"]["rgb"].cpu().numpy()
        assert rgb.shape[-3:] == (128, 128, 3)
        assert rgb.std() > 10 and len(np.unique(rgb.reshape(-1, 3), axis=0)) > 100
    finally:
        env.close()
