"""A Panda agent with decimated visual meshes, for fast CPU (lavapipe) rendering.

On CPU rendering the Panda's visual meshes (~135k triangles) dominate the cost of a camera
capture.  This module builds, once per machine and lazily, a copy of ManiSkill's
``panda_v2.urdf`` whose *visual* meshes are decimated with ``fast-simplification``, and registers
a ManiSkill agent ``panda_decimated`` that loads it.  Collision geometry, kinematics, controllers
and keyframes are exactly those of the stock ``panda`` agent.

Importing this module registers the agent (and a small task-compat shim, see
:func:`_install_task_compat`); no mesh is generated until the agent is first instantiated or
:func:`ensure_decimated_panda` is called.

Example::

    import gymnasium as gym
    import mani_skill.envs  # noqa: F401
    from grounder.envs.robot import DECIMATED_PANDA_UID

    env = gym.make("PickCube-v1", robot_uids=DECIMATED_PANDA_UID, obs_mode="rgb",
                   render_backend="cpu")
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import threading
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
from mani_skill import PACKAGE_ASSET_DIR
from mani_skill.agents.registration import register_agent
from mani_skill.agents.robots.panda.panda import Panda

__all__ = [
    "DECIMATED_PANDA_UID",
    "DEFAULT_DECIMATION_RATIO",
    "PandaDecimated",
    "cache_root",
    "decimated_panda_dir",
    "ensure_decimated_panda",
]

DECIMATED_PANDA_UID = "panda_decimated"
"""ManiSkill agent uid of the decimated Panda (pass as ``robot_uids``)."""

DEFAULT_DECIMATION_RATIO = 0.1
"""Fraction of visual faces kept by default (~10% renders ~2x faster and looks the same)."""

CACHE_ENV_VAR = "VLA_GROUNDER_CACHE"
"""Environment variable overriding the cache root (default ``~/.cache/vla_grounder``)."""

SOURCE_PANDA_DIR = Path(PACKAGE_ASSET_DIR) / "robots" / "panda"
SOURCE_URDF_NAME = "panda_v2.urdf"

# Bump whenever the generated output changes, so stale caches get rebuilt.
_FORMAT_VERSION = 3
_MANIFEST = "manifest.json"
# Sub-meshes this small (e.g. link6's red/green/blue indicator decals, 14-38 faces) are kept
# verbatim: decimating them saves nothing measurable and would destroy their shape.
_MIN_FACES_TO_DECIMATE = 100
# Edges sharper than this stay hard after re-computing normals (CAD parts have real creases;
# fully smooth normals on a welded low-poly mesh look blobby).
_CREASE_ANGLE_DEG = 30.0
# Max p99 surface deviation of a decimated sub-mesh (metres): well under a pixel of the
# 128x128 sensor (~8 mm at 0.5 m) and ~1 px of the 512x512 human render.
_MAX_ERROR_M = 2e-3

_ensure_lock = threading.Lock()
_ensured: dict[Path, Path] = {}  # out_dir -> verified URDF (skip re-reading the manifest)


# --------------------------------------------------------------------------- #
# Cache generation
# --------------------------------------------------------------------------- #
def cache_root() -> Path:
    """Return the cache root: ``$VLA_GROUNDER_CACHE`` or ``~/.cache/vla_grounder``."""
    env = os.environ.get(CACHE_ENV_VAR)
    return Path(env).expanduser() if env else Path.home() / ".cache" / "vla_grounder"


def _check_ratio(ratio: float) -> float:
    ratio = float(ratio)
    if not 0.0 < ratio <= 1.0:
        raise ValueError(f"decimation ratio must be in (0, 1], got {ratio}")
    return ratio


def decimated_panda_dir(ratio: float = DEFAULT_DECIMATION_RATIO) -> Path:
    """Directory holding the decimated Panda for ``ratio`` (may not exist yet)."""
    return cache_root() / f"panda_decimated_{_check_ratio(ratio):g}"


def _expected_manifest(ratio: float) -> dict[str, Any]:
    # The URDF references the wheel's collision meshes by absolute path, so a cache built
    # against another mani-skill install/venv must be rebuilt rather than reused.
    return {
        "format_version": _FORMAT_VERSION,
        "ratio": ratio,
        "source_dir": str(SOURCE_PANDA_DIR.resolve()),
    }


def _is_valid(out_dir: Path, ratio: float) -> bool:
    try:
        manifest = json.loads((out_dir / _MANIFEST).read_text())
    except (OSError, ValueError):
        return False
    expected = _expected_manifest(ratio)
    if any(manifest.get(k) != v for k, v in expected.items()):
        return False
    return (out_dir / SOURCE_URDF_NAME).is_file()


def ensure_decimated_panda(ratio: float = DEFAULT_DECIMATION_RATIO) -> Path:
    """Return the path of the decimated Panda URDF, generating it on first use.

    Generation (~1 s) writes into a temporary sibling directory that is renamed into place, so
    concurrent processes never observe a half-written cache: the first rename wins and the
    loser discards its copy.

    Args:
        ratio: fraction of visual faces to keep, in ``(0, 1]``.

    Returns:
        Path to ``panda_v2.urdf`` inside :func:`decimated_panda_dir`.
    """
    ratio = _check_ratio(ratio)
    with _ensure_lock:
        out_dir = decimated_panda_dir(ratio)
        cached = _ensured.get(out_dir)
        if cached is not None and cached.is_file():
            return cached
        if not _is_valid(out_dir, ratio):
            _build_atomically(out_dir, ratio)
        urdf = out_dir / SOURCE_URDF_NAME
        _ensured[out_dir] = urdf
        return urdf


def _build_atomically(out_dir: Path, ratio: float) -> None:
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=out_dir.parent))
    os.chmod(tmp, 0o755)  # mkdtemp is 0700; the cache may be shared between users
    try:
        _generate(tmp, ratio)
        if out_dir.exists() and not _is_valid(out_dir, ratio):
            # Stale cache (old format / other venv): move it aside first, since rename()
            # cannot replace a non-empty directory.
            stale = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.stale-", dir=out_dir.parent))
            try:
                os.rename(out_dir, stale / "old")
            except FileNotFoundError:
                pass  # another process already moved it
            shutil.rmtree(stale, ignore_errors=True)
        try:
            os.rename(tmp, out_dir)
        except OSError:
            # Lost the race: another process renamed its (equivalent) copy first.
            if not _is_valid(out_dir, ratio):
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _generate(dst: Path, ratio: float) -> None:
    """Write the decimated URDF, SRDF, visual meshes and manifest into ``dst``."""
    tree = ET.parse(SOURCE_PANDA_DIR / SOURCE_URDF_NAME)
    visual_map: dict[str, str] = {}
    stats: dict[str, dict[str, int]] = {}
    for link in tree.getroot().iter("link"):
        for kind in ("visual", "collision"):
            for elem in link.findall(kind):
                mesh = elem.find("geometry/mesh")
                if mesh is None:
                    continue
                src_rel = mesh.attrib["filename"]
                src = (SOURCE_PANDA_DIR / src_rel).resolve()
                if kind == "collision":
                    # Reference the wheel's collision meshes (and their precomputed
                    # .convex.stl) directly so physics is bit-for-bit the stock Panda's.
                    mesh.set("filename", str(src))
                    continue
                if src_rel not in visual_map:
                    rel = f"meshes/visual/{Path(src_rel).stem}.glb"
                    (dst / rel).parent.mkdir(parents=True, exist_ok=True)
                    stats[src_rel] = _decimate_visual(src, dst / rel, ratio)
                    visual_map[src_rel] = rel
                mesh.set("filename", visual_map[src_rel])
    tree.write(dst / SOURCE_URDF_NAME, encoding="utf-8", xml_declaration=True)
    # Motion planners look for the SRDF next to the URDF (urdf_path.replace(".urdf", ".srdf")).
    srdf = SOURCE_PANDA_DIR / SOURCE_URDF_NAME.replace(".urdf", ".srdf")
    if srdf.is_file():
        shutil.copy2(srdf, dst / srdf.name)
    manifest = {**_expected_manifest(ratio), "meshes": stats}
    (dst / _MANIFEST).write_text(json.dumps(manifest, indent=2))


def _decimate_visual(src: Path, dst: Path, ratio: float) -> dict[str, int]:
    """Decimate every sub-mesh of a visual mesh file and save it as ``.glb``.

    The Panda visuals are glTF scenes with one sub-mesh per PBR material (white shell, black
    joints, coloured decals).  Each sub-mesh keeps its own material, and the scene graph
    (node transforms) is reused, so colours and placement are unchanged.
    """
    import trimesh  # heavy; only needed when generating

    scene = trimesh.load(src, force="scene")
    before = after = 0
    for name, mesh in list(scene.geometry.items()):
        if not isinstance(mesh, trimesh.Trimesh):
            continue
        before += len(mesh.faces)
        new = _decimate_mesh(mesh, ratio)
        after += len(new.faces)
        scene.geometry[name] = new
    dst.write_bytes(trimesh.exchange.gltf.export_glb(scene, include_normals=True))
    return {"faces_before": before, "faces_after": after}


def _decimate_mesh(mesh: Any, ratio: float) -> Any:
    """Return a decimated copy of one ``trimesh.Trimesh`` with the same material.

    Starts at ``ratio`` of the faces and grows the budget (x1.5) until the symmetric p99
    surface deviation is below :data:`_MAX_ERROR_M`.  A uniform 10% is fine for the big white
    shells (~1 mm error) but collapses the small black parts (up to ~9 mm: finger pads sink
    into the finger, black rims let the white body show through), so those get more faces.
    """
    import fast_simplification
    import trimesh

    if ratio >= 1.0 or len(mesh.faces) < _MIN_FACES_TO_DECIMATE:
        return mesh
    # The glb stores split (per-face) vertices; weld them by position first, otherwise every
    # triangle is an island and no edge can collapse.
    welded = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)
    n_faces = len(welded.faces)
    ref = _SurfaceDistance(welded)
    target = max(4, int(np.ceil(n_faces * ratio)))
    while True:
        # preserve_border keeps open boundaries fixed (several parts are open shells whose
        # rims abut another sub-mesh; letting them shrink opens visible gaps).
        verts, faces = fast_simplification.simplify(
            welded.vertices, welded.faces, target_count=target, preserve_border=True
        )
        out = trimesh.Trimesh(verts, faces, process=True, validate=True)
        if target >= n_faces or ref.symmetric_p99(out) <= _MAX_ERROR_M:
            break
        target = min(n_faces, int(target * 1.5))
    out = trimesh.graph.smooth_shade(out, angle=np.radians(_CREASE_ANGLE_DEG))
    out.visual = _copy_material_visual(mesh)
    return out


class _SurfaceDistance:
    """Approximate p99 surface-to-surface distance against a fixed reference mesh.

    No rtree in the env, so closest points are found among the k triangles with the nearest
    centroids after subdividing to <=4 mm edges (CAD tessellations have long slivers whose
    centroids are far from most of their surface).
    """

    def __init__(self, reference: Any, n_samples: int = 1500, k: int = 8) -> None:
        import trimesh

        self._k = k
        self._n = n_samples
        self._ref_points = trimesh.sample.sample_surface(reference, n_samples, seed=0)[0]
        self._ref_tris, self._ref_tree = self._index(reference)

    @staticmethod
    def _index(mesh: Any) -> tuple[np.ndarray, Any]:
        import trimesh
        from scipy.spatial import cKDTree

        v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, 4e-3, max_iter=20)
        tris = v[f]
        return tris, cKDTree(tris.mean(axis=1))

    def _dist(self, points: np.ndarray, tris: np.ndarray, tree: Any) -> np.ndarray:
        import trimesh

        k = min(self._k, len(tris))
        idx = tree.query(points, k=k)[1].reshape(len(points), k)
        rep = np.repeat(points, k, axis=0)
        closest = trimesh.triangles.closest_point(tris[idx.ravel()], rep)
        return np.linalg.norm(closest - rep, axis=1).reshape(len(points), k).min(axis=1)

    def symmetric_p99(self, other: Any) -> float:
        """p99 of reference->other and other->reference distances, whichever is larger."""
        import trimesh

        tris, tree = self._index(other)
        there = self._dist(self._ref_points, tris, tree)
        pts = trimesh.sample.sample_surface(other, self._n, seed=0)[0]
        back = self._dist(pts, self._ref_tris, self._ref_tree)
        return float(max(np.percentile(there, 99), np.percentile(back, 99)))


def _copy_material_visual(mesh: Any) -> Any:
    """Material-only visuals for a re-meshed geometry (no UVs: Panda parts are untextured)."""
    import trimesh

    visual = mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals) and visual.material is not None:
        material = visual.material.copy()
    else:
        # Colour-per-vertex/face source: fall back to its dominant colour.
        material = trimesh.visual.material.PBRMaterial(baseColorFactor=visual.main_color)
    return trimesh.visual.TextureVisuals(material=material)


# --------------------------------------------------------------------------- #
# Agent
# --------------------------------------------------------------------------- #
class _LazyDecimatedURDF:
    """Descriptor: ``urdf_path`` that generates the decimated URDF on first read.

    ``BaseAgent.__init__`` reads ``self.urdf_path`` in ``_load_articulation`` (and the Panda's
    IK controller configs read it again), so a lazy attribute defers the one-off generation
    to the first agent construction instead of import/registration time.
    """

    def __get__(self, obj: object, owner: type) -> str:
        return str(ensure_decimated_panda(owner.decimation_ratio))


@register_agent()
class PandaDecimated(Panda):
    """The stock ManiSkill Panda with visual meshes decimated to ``decimation_ratio``.

    Subclass and override ``uid`` and ``decimation_ratio`` (then ``@register_agent()``) for a
    different ratio.
    """

    uid = DECIMATED_PANDA_UID
    decimation_ratio: float = DEFAULT_DECIMATION_RATIO
    urdf_path = _LazyDecimatedURDF()  # type: ignore[assignment]
