"""Procedural object and receptacle library for the PutOnPlateInScene25 task family.

RL4VLA's ``PutOnPlateInScene25`` uses 25 scanned source objects (16 for training, 9 held out
for OOD evaluation) and a set of plates/receptacles, all downloaded as textured meshes.  We
cannot download assets, so every object here is built in code from a handful of low-poly
meshes (ellipsoids, capsules, revolved profiles, boxes) generated with ``trimesh`` and written
once to a small on-disk cache.  Each object is meant to be recognisable from its colour and
silhouette in a 128x128 third-person camera image.

Conventions
-----------
* **Objects** (:class:`ObjectSpec`): the actor origin is the centre of the object's
  axis-aligned bounding box, which spans exactly ``[-half_size, +half_size]`` in the actor
  frame.  The geometry is modelled in its stable resting pose (bottom face at
  ``z = -half_size[2]``), so an object placed at ``z = table_z + half_size[2]`` with an
  identity (or z-only) rotation rests on the table.  The long horizontal axis is ``x``; the
  gripper closes along ``y`` (``grasp_width <= 2 * half_size[1] <= 0.07`` m).  Upright
  objects (can, mug, champagne glass) stand along ``z``.  Every object has a flat-bottomed
  convex collision hull so round things do not roll away.
* **Receptacles** (:class:`PlateSpec`): the actor origin is the centre of the *bottom* face,
  so a receptacle placed at ``z = table_z`` rests on the table, its rim (highest point) is at
  ``table_z + 2 * half_size[2]`` and the surface objects rest on is at
  ``table_z + spec.surface_height``.

Meshes are written once, content-addressed, to ``$VLA_GROUNDER_MESH_CACHE`` (default
``~/.cache/vla_grounder/meshes``); writes are atomic so parallel workers can share the cache.

Physics: friction 1.0 (static and dynamic), restitution 0, object masses 30-200 g (the density
is derived from the collision-hull volume so ``spec.mass`` is what PhysX ends up with).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

# trimesh and sapien load on the first mesh or actor built, not on import: the catalogue
# above the meshes is what the spec sampler (``import grounder.envs``) needs, in well
# under a second; trimesh alone takes about one.
if TYPE_CHECKING:
    import trimesh
    from sapien.physx import PhysxMaterial

__all__ = [
    "OBJECTS",
    "PLATES",
    "ObjectSpec",
    "PlateSpec",
    "build_object",
    "build_plate",
    "get_object",
    "get_plate",
    "object_geometry",
    "objects_for_split",
    "plate_geometry",
]

RGB = tuple[float, float, float]

# Panda hand: 0.08 m max opening; keep a margin for the finger pads.
MAX_GRASP_WIDTH = 0.07


# --------------------------------------------------------------------------------------
# Specs
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ObjectSpec:
    """A graspable source object.

    Attributes:
        name: object name used in instructions ('carrot', 'champagne glass', ...).
        colour: dominant colour word.
        shape: simple shape word ('long', 'round', 'cylinder', 'box', 'curved', ...).
        description: visual description without the name, e.g. 'long orange object'.
        split: 'train' or 'test' (RL4VLA: 16 train, 9 held-out test objects).
        half_size: axis-aligned half extents (m) of the built object in its own frame.
        grasp_width: width (m) across the fingers when grasped along the object's y axis.
        mass: total mass (kg) of the built actor.
    """

    name: str
    colour: str
    shape: str
    description: str
    split: str
    half_size: tuple[float, float, float]
    grasp_width: float
    mass: float = 0.08


@dataclass(frozen=True)
class PlateSpec:
    """A receptacle (plate, bowl, tray, towel, ...) that objects are put on.

    Attributes:
        name: receptacle name used in instructions ('plate', 'blue bowl', ...).
        colour: dominant colour word.
        description: visual description without the name.
        half_size: axis-aligned half extents (m); the origin is the centre of the bottom face.
        kind: geometry family ('plate', 'bowl', 'tray', 'basket', 'towel', 'mat', 'board').
        surface_height: height (m) above the origin of the floor objects rest on.
    """

    name: str
    colour: str
    description: str
    half_size: tuple[float, float, float]
    kind: str = "plate"
    surface_height: float = 0.004


def _obj(
    name: str,
    colour: str,
    shape: str,
    description: str,
    split: str,
    half_size: tuple[float, float, float],
    mass: float,
) -> ObjectSpec:
    # Every object is grasped across its full y extent.
    return ObjectSpec(name, colour, shape, description, split, half_size, 2 * half_size[1], mass)


# Index order follows RL4VLA: ids 0-15 train, 16-24 test.  (One row per object, so the
# table stays readable.)
# fmt: off
OBJECTS: tuple[ObjectSpec, ...] = (
    _obj("carrot", "orange", "long", "long orange object with green leaves", "train", (0.065, 0.02, 0.018), 0.06),
    _obj("eggplant", "purple", "long", "long purple object with a green cap", "train", (0.065, 0.027, 0.025), 0.12),
    _obj("banana", "yellow", "curved", "curved yellow object", "train", (0.07, 0.03, 0.016), 0.09),
    _obj("corn", "yellow", "long", "long yellow object with green husk leaves", "train", (0.07, 0.026, 0.022), 0.12),
    _obj("cucumber", "green", "long", "long dark green object", "train", (0.07, 0.019, 0.018), 0.1),
    _obj("lemon", "yellow", "oval", "small oval yellow object with pointed ends", "train", (0.04, 0.028, 0.026), 0.07),
    _obj("tomato", "red", "round", "small round red object with a green top", "train", (0.032, 0.032, 0.026), 0.08),
    _obj("sponge", "green", "box", "flat green and yellow block", "train", (0.05, 0.032, 0.018), 0.03),
    _obj("cube", "blue", "cube", "small blue block with square faces", "train", (0.025, 0.025, 0.025), 0.06),
    _obj("orange", "orange", "round", "round orange ball", "train", (0.034, 0.034, 0.031), 0.12),
    _obj("bread", "brown", "loaf", "brown loaf-shaped object", "train", (0.065, 0.032, 0.026), 0.06),
    _obj("can", "red", "cylinder", "red upright cylinder with a silver top", "train", (0.03, 0.03, 0.055), 0.1),
    _obj("mushroom", "white", "dome", "small white dome on a short stem", "train", (0.034, 0.034, 0.025), 0.04),
    _obj("grapes", "purple", "cluster", "bunch of small purple balls", "train", (0.05, 0.033, 0.018), 0.1),
    _obj("donut", "pink", "ring", "ring-shaped object with pink icing", "train", (0.031, 0.031, 0.013), 0.05),
    _obj("marker", "black", "stick", "thin black stick with a red cap", "train", (0.065, 0.012, 0.012), 0.03),
    _obj("pepper", "red", "bell", "red bell-shaped object with a green stem", "test", (0.034, 0.034, 0.038), 0.12),
    _obj("potato", "brown", "oval", "lumpy brown oval object", "test", (0.045, 0.03, 0.025), 0.15),
    _obj("champagne glass", "grey", "glass", "clear glass on a thin stem", "test", (0.03, 0.03, 0.062), 0.08),
    _obj("avocado", "green", "oval", "halved green oval with a brown pit", "test", (0.045, 0.03, 0.017), 0.1),
    _obj("watermelon slice", "red", "wedge", "red triangular slice with a green rind", "test", (0.05, 0.034, 0.013), 0.08),
    _obj("egg", "white", "oval", "small white oval object", "test", (0.03, 0.022, 0.021), 0.05),
    _obj("hamburger", "brown", "stack", "round brown stack with green and yellow layers", "test", (0.034, 0.034, 0.028), 0.12),
    _obj("rubber duck", "yellow", "duck", "small yellow duck with an orange beak", "test", (0.044, 0.028, 0.032), 0.04),
    _obj("mug", "blue", "cylinder", "blue cup with a handle", "test", (0.04, 0.03, 0.04), 0.15),
)
# fmt: on


# Flat receptacles carry thin decals (stripes, borders) this far above their top face.
_DECAL = 0.0004


def _plate(
    name: str, colour: str, description: str, half_size: tuple[float, float, float], kind: str
) -> PlateSpec:
    # Floor heights mirror the profiles built in _plate_parts.
    surface = {
        "plate": 0.004,
        "bowl": 0.005,
        "tray": 0.005,
        "basket": 0.005,
        "towel": 2 * half_size[2] - _DECAL,
        "mat": 2 * half_size[2] - _DECAL,
        "board": 2 * half_size[2] - _DECAL,
    }[kind]
    return PlateSpec(name, colour, description, half_size, kind, surface)


# fmt: off
PLATES: tuple[PlateSpec, ...] = (
    _plate("plate", "white", "round white dish", (0.085, 0.085, 0.009), "plate"),
    _plate("blue plate", "blue", "round blue dish", (0.085, 0.085, 0.009), "plate"),
    _plate("green plate", "green", "round green dish", (0.085, 0.085, 0.009), "plate"),
    _plate("red plate", "red", "round red dish", (0.085, 0.085, 0.009), "plate"),
    _plate("yellow plate", "yellow", "round yellow dish", (0.08, 0.08, 0.009), "plate"),
    _plate("pink plate", "pink", "round pink dish", (0.08, 0.08, 0.009), "plate"),
    _plate("black plate", "black", "round black dish", (0.09, 0.09, 0.009), "plate"),
    _plate("bowl", "white", "deep round white container", (0.075, 0.075, 0.025), "bowl"),
    _plate("blue bowl", "blue", "deep round blue container", (0.075, 0.075, 0.025), "bowl"),
    _plate("orange bowl", "orange", "deep round orange container", (0.075, 0.075, 0.025), "bowl"),
    _plate("tray", "brown", "flat brown wooden rectangle with a low rim", (0.1, 0.075, 0.011), "tray"),
    _plate("metal tray", "grey", "flat grey metal rectangle with a low rim", (0.1, 0.075, 0.011), "tray"),
    _plate("basket", "brown", "open woven box", (0.09, 0.07, 0.025), "basket"),
    _plate("towel", "blue", "folded light blue cloth with stripes", (0.09, 0.07, 0.004), "towel"),
    _plate("red towel", "red", "folded red cloth with stripes", (0.09, 0.07, 0.004), "towel"),
    _plate("placemat", "purple", "thin purple rectangle with a light border", (0.1, 0.075, 0.002), "mat"),
    _plate("cutting board", "beige", "light wooden board with a handle", (0.1, 0.07, 0.008), "board"),
)
# fmt: on


def _lookup(specs: Sequence[ObjectSpec] | Sequence[PlateSpec], name: str, what: str):
    for spec in specs:
        if spec.name == name:
            return spec
    names = ", ".join(repr(s.name) for s in specs)
    raise ValueError(f"unknown {what} {name!r}; known {what}s: {names}")


def get_object(name: str) -> ObjectSpec:
    """Return the :class:`ObjectSpec` called ``name`` (ValueError listing names otherwise)."""
    return _lookup(OBJECTS, name, "object")


def get_plate(name: str) -> PlateSpec:
    """Return the :class:`PlateSpec` called ``name`` (ValueError listing names otherwise)."""
    return _lookup(PLATES, name, "plate")


def objects_for_split(split: str) -> tuple[ObjectSpec, ...]:
    """Objects of RL4VLA split ``'train'`` (16) or ``'test'`` (9), in id order."""
    if split not in ("train", "test"):
        raise ValueError(f"unknown split {split!r}; expected 'train' or 'test'")
    return tuple(s for s in OBJECTS if s.split == split)


# --------------------------------------------------------------------------------------
# Mesh helpers (all lengths in metres)
# --------------------------------------------------------------------------------------
@dataclass
class _Part:
    """One piece of an object: a mesh, its colour and whether it is visual and/or collision."""

    mesh: trimesh.Trimesh
    rgb: RGB | None = None
    visual: bool = True
    collide: bool = False
    roughness: float = 0.7
    metallic: float = 0.0


def _v(part_rgb: RGB | None, mesh: trimesh.Trimesh, collide: bool = False, **kw) -> _Part:
    return _Part(mesh, part_rgb, visual=True, collide=collide, **kw)


def _hull(meshes: Sequence[trimesh.Trimesh]) -> _Part:
    """Collision-only convex hull of several meshes."""
    import trimesh
    pts = np.concatenate([m.vertices for m in meshes])
    return _Part(trimesh.convex.convex_hull(pts), None, visual=False, collide=True)


def _moved(
    mesh: trimesh.Trimesh, t=(0.0, 0.0, 0.0), rot: np.ndarray | None = None
) -> trimesh.Trimesh:
    m = mesh.copy()
    if rot is not None:
        m.apply_transform(rot)
    m.apply_translation(t)
    return m


def _rot(axis: Sequence[float], angle: float) -> np.ndarray:
    from trimesh import transformations as tf
    return tf.rotation_matrix(angle, axis)


@cache
def _z_to_x() -> np.ndarray:
    """The rotation that maps +z onto +x."""
    return _rot([0, 1, 0], np.pi / 2)


def _ellipsoid(r: Sequence[float], t=(0.0, 0.0, 0.0), subdiv: int = 2, rot=None) -> trimesh.Trimesh:
    import trimesh
    m = trimesh.creation.icosphere(subdivisions=subdiv)
    m.apply_scale(r)
    return _moved(m, t, rot)


def _box(half: Sequence[float], t=(0.0, 0.0, 0.0), rot=None) -> trimesh.Trimesh:
    import trimesh
    return _moved(trimesh.creation.box(extents=2 * np.asarray(half)), t, rot)


def _cyl_z(
    radius: float, height: float, t=(0.0, 0.0, 0.0), sections: int = 16, rot=None
) -> trimesh.Trimesh:
    import trimesh
    return _moved(
        trimesh.creation.cylinder(radius=radius, height=height, sections=sections), t, rot
    )


def _capsule_x(
    length: float, radius: float, t=(0.0, 0.0, 0.0), scale=(1.0, 1.0, 1.0)
) -> trimesh.Trimesh:
    """Capsule along x with total length ``length``; ``scale`` squashes its cross-section."""
    import trimesh
    m = trimesh.creation.capsule(height=length - 2 * radius, radius=radius, count=[10, 6])
    m.apply_transform(_z_to_x())
    m.apply_scale(scale)
    return _moved(m, t)


def _revolve(
    profile: Sequence[Sequence[float]], sections: int = 24, axis_x: bool = False
) -> trimesh.Trimesh:
    """Solid of revolution of a closed (r, z) profile about z (or about x if ``axis_x``)."""
    import trimesh
    m = trimesh.creation.revolve(np.asarray(profile, dtype=float), sections=sections)
    if m.volume < 0:
        m.invert()
    if axis_x:
        m.apply_transform(_z_to_x())
    return m


def _tube(
    centres: np.ndarray, radii: Sequence[float], sections: int = 8, squash: float = 1.0
) -> trimesh.Trimesh:
    """Closed tube through ``centres`` (n, 3) in the xy plane with per-ring ``radii``.

    ``squash`` scales the vertical (z) radius; the ends are capped with a single vertex.
    """
    import trimesh
    n = len(centres)
    tang = np.gradient(centres, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    up = np.array([0.0, 0.0, 1.0])
    side = np.cross(up, tang)
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    ang = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    rings = [
        centres[i]
        + radii[i] * (np.cos(ang)[:, None] * side[i] + squash * np.sin(ang)[:, None] * up)
        for i in range(n)
    ]
    verts = np.vstack([*rings, centres[0], centres[-1]])
    faces = []
    for i in range(n - 1):
        for j in range(sections):
            a, b = i * sections + j, i * sections + (j + 1) % sections
            c, d = a + sections, b + sections
            faces += [(a, b, d), (a, d, c)]
    s0, s1 = n * sections, n * sections + 1
    for j in range(sections):
        faces.append((s0, (j + 1) % sections, j))
        faces.append((s1, (n - 1) * sections + j, (n - 1) * sections + (j + 1) % sections))
    m = trimesh.Trimesh(verts, np.asarray(faces), process=True)
    m.fix_normals()
    return m


def _flatten_bottom(parts: Sequence[_Part], frac: float) -> None:
    """Clamp every vertex below ``zmin + frac * height`` up to that plane.

    A flat facet at the bottom of the collision hull keeps round or lying-cylindrical objects
    from rolling (PhysX has no rolling resistance); from the camera it is invisible.
    """
    if frac <= 0:
        return
    lo = min(p.mesh.bounds[0, 2] for p in parts)
    hi = max(p.mesh.bounds[1, 2] for p in parts)
    zcut = lo + frac * (hi - lo)
    for p in parts:
        v = p.mesh.vertices.copy()
        v[:, 2] = np.maximum(v[:, 2], zcut)
        p.mesh.vertices = v


def _fit(parts: Sequence[_Part], half: Sequence[float]) -> None:
    """Centre and scale all parts so their joint bbox is exactly ``[-half, half]``.

    Recipes are drawn close to the spec's size; this removes residual mismatch so
    ``spec.half_size`` is always exact.
    """
    lo = np.min([p.mesh.bounds[0] for p in parts], axis=0)
    hi = np.max([p.mesh.bounds[1] for p in parts], axis=0)
    scale = 2 * np.asarray(half) / (hi - lo)
    for p in parts:
        p.mesh.apply_translation(-(lo + hi) / 2)
        p.mesh.apply_scale(scale)


# --------------------------------------------------------------------------------------
# Colours
# --------------------------------------------------------------------------------------
ORANGE: RGB = (1.0, 0.42, 0.03)
LEAF: RGB = (0.15, 0.55, 0.08)
DARK_GREEN: RGB = (0.08, 0.3, 0.06)
PURPLE: RGB = (0.28, 0.06, 0.33)
YELLOW: RGB = (1.0, 0.86, 0.15)
CORN_YELLOW: RGB = (0.98, 0.72, 0.05)
BROWN: RGB = (0.45, 0.27, 0.12)
RED: RGB = (0.85, 0.07, 0.05)
WHITE: RGB = (0.94, 0.93, 0.9)
SILVER: RGB = (0.78, 0.78, 0.8)


# --------------------------------------------------------------------------------------
# Object recipes: each takes half extents (hx, hy, hz) and returns parts drawn roughly at
# that size.  Per-recipe comments say what makes the object recognisable.
# --------------------------------------------------------------------------------------
def _carrot(h):
    hx, hy, hz = h
    L = 2 * hx * 0.78  # body length; the rest is leaves
    r = hy
    # Tapered body: thick rounded end at -x, pointed tip at +x.
    prof = [
        (0, 0),
        (0.75 * r, 0.0),
        (r, 0.08 * L),
        (0.85 * r, 0.45 * L),
        (0.45 * r, 0.85 * L),
        (0.08 * r, L),
        (0, L),
    ]
    body = _revolve(prof, sections=12, axis_x=True)
    body.apply_translation([hx - L, 0, 0])
    body.apply_scale([1, 1, hz / hy])
    x0 = hx - L
    leaves = [
        _ellipsoid(
            (0.03, 0.007, 0.004), (x0 - 0.014, 0.006 * s, 0.002), 1, _rot([0, 0, 1], 0.45 * s)
        )
        for s in (-1, 0, 1)
    ]
    return [_v(ORANGE, body, collide=True)] + [_v(LEAF, lf) for lf in leaves]


def _eggplant(h):
    hx, hy, hz = h
    # Bulbous purple body, fatter at +x, with a green calyx and stem at -x.
    body = [
        _ellipsoid((0.62 * hx, hy, hz), (0.3 * hx, 0, 0)),
        _ellipsoid((0.5 * hx, 0.7 * hy, 0.7 * hz), (-0.3 * hx, 0, -0.25 * hz)),
    ]
    cap = _ellipsoid((0.14 * hx, 0.62 * hy, 0.62 * hz), (-0.72 * hx, 0, -0.2 * hz), 1)
    stem = _cyl_z(0.005, 0.2 * hx, (-0.9 * hx, 0, -0.2 * hz), 6, _z_to_x())
    return [_v(PURPLE, m, roughness=0.3) for m in body] + [
        _v(LEAF, cap),
        _v(LEAF, stem),
        _hull(body + [cap, stem]),
    ]


def _banana(h):
    hx, hy, hz = h
    # One smooth pentagonal tube along an arc bending towards +y, with brown tips.
    n = 11
    ang = np.linspace(-0.8, 0.8, n)
    R = hx / np.sin(0.8)
    pts = np.stack([R * np.sin(ang), -R * np.cos(ang), np.zeros(n)], 1)
    t = np.linspace(-1, 1, n)
    radii = hz * np.clip(1.05 * np.sqrt(1 - t**2) ** 0.6, 0.18, 1.0)
    body = _tube(pts, radii, sections=5)
    parts = [_v(YELLOW, body, roughness=0.5)]
    # Collision: one hull per pair of rings, so the concave inner curve stays empty.
    for k in range(n - 1):
        ring = [_ellipsoid((radii[m], radii[m], radii[m]), pts[m], 0) for m in (k, k + 1)]
        parts.append(_hull(ring))
    for end in (pts[0], pts[-1]):
        parts.append(_v((0.25, 0.17, 0.06), _ellipsoid((0.006, 0.006, 0.004), end, 1)))
    return parts


def _corn(h):
    hx, hy, hz = h
    # Yellow cob with light-green husk leaves wrapping its -x half and splaying out.
    cob = _capsule_x(2 * hx * 0.85, hz * 0.85, (0.1 * hx, 0, 0), scale=(1, hy / hz * 0.85, 1))
    husk_c: RGB = (0.45, 0.7, 0.22)
    husks = [
        _ellipsoid(
            (0.55 * hx, 0.3 * hy, 0.55 * hz),
            (-0.4 * hx, s * 0.7 * hy, -0.25 * hz),
            1,
            _rot([0, 0, 1], -0.25 * s),
        )
        for s in (-1, 1)
    ]
    husks.append(_ellipsoid((0.4 * hx, 0.55 * hy, 0.5 * hz), (-0.55 * hx, 0, -0.3 * hz), 1))
    return [_v(CORN_YELLOW, cob)] + [_v(husk_c, m) for m in husks] + [_hull([cob, *husks])]


def _cucumber(h):
    hx, hy, hz = h
    body = _capsule_x(2 * hx, hz, scale=(1, hy / hz, 1))
    tip = _ellipsoid((0.006, 0.6 * hy, 0.6 * hz), (hx - 0.003, 0, 0), 1)
    return [_v(DARK_GREEN, body, collide=True, roughness=0.4), _v((0.55, 0.6, 0.25), tip)]


def _lemon(h):
    hx, hy, hz = h
    body = _ellipsoid((0.82 * hx, hy, hz))
    nubs = [
        _ellipsoid((0.25 * hx, 0.22 * hy, 0.22 * hz), (s * 0.78 * hx, 0, 0), 1) for s in (-1, 1)
    ]
    return [_v((1.0, 0.93, 0.1), m, roughness=0.5) for m in [body, *nubs]] + [_hull([body, *nubs])]


def _tomato(h):
    hx, hy, hz = h
    # Squat red sphere with a green five-leaf star calyx on top.
    body = _ellipsoid((hx, hy, 0.9 * hz), (0, 0, -0.1 * hz))
    leaves = [
        _ellipsoid(
            (0.4 * hx, 0.1 * hy, 0.1 * hz),
            (0.3 * hx * np.cos(a), 0.3 * hx * np.sin(a), 0.78 * hz),
            1,
            _rot([0, 0, 1], a),
        )
        for a in np.linspace(0, 2 * np.pi, 5, endpoint=False)
    ]
    stem = _cyl_z(0.0035, 0.2 * hz, (0, 0, 0.85 * hz), 6)
    return [_v(RED, body, collide=True, roughness=0.3)] + [_v(LEAF, m) for m in [*leaves, stem]]


def _sponge(h):
    hx, hy, hz = h
    # Kitchen sponge: yellow foam block with a green scouring layer on top.
    foam = _box((hx, hy, 0.68 * hz), (0, 0, -0.32 * hz))
    scour = _box((hx, hy, 0.32 * hz), (0, 0, 0.68 * hz))
    return [
        _v((1.0, 0.85, 0.25), foam, collide=True, roughness=0.9),
        _v((0.1, 0.55, 0.2), scour, collide=True, roughness=0.9),
    ]


def _cube(h):
    return [_v((0.1, 0.3, 0.9), _box(h), collide=True)]


def _orange(h):
    hx, hy, hz = h
    body = _ellipsoid((hx, hy, hz), subdiv=2)
    nub = _cyl_z(0.004, 0.004, (0, 0, 0.97 * hz), 6)
    return [_v((1.0, 0.52, 0.0), body, collide=True, roughness=0.6), _v((0.3, 0.4, 0.1), nub)]


def _bread(h):
    hx, hy, hz = h
    # Loaf: pale box base under a domed dark-crust top.
    base = _box((0.8 * hx, 0.95 * hy, 0.45 * hz), (0, 0, -0.55 * hz))  # hidden under the dome
    top = _capsule_x(2 * hx, hy, (0, 0, -0.1 * hz), scale=(1, 1, 1.1 * hz / hy))
    return [
        _v((0.72, 0.45, 0.2), base),
        _v((0.58, 0.32, 0.12), top, roughness=0.8),
        _hull([base, top]),
    ]


def _can(h):
    hx, hy, hz = h
    body = _cyl_z(hx, 1.7 * hz, (0, 0, 0), 16)
    lid = _cyl_z(0.92 * hx, 0.15 * hz, (0, 0, 0.925 * hz), 16)
    foot = _cyl_z(0.92 * hx, 0.15 * hz, (0, 0, -0.925 * hz), 16)
    band = _cyl_z(1.01 * hx, 0.25 * hz, (0, 0, 0.2 * hz), 16)
    metal = {"roughness": 0.25, "metallic": 0.8}
    return [
        _v(RED, body, roughness=0.4),
        _v(WHITE, band),
        _v(SILVER, lid, **metal),
        _v(SILVER, foot, **metal),
        _hull([body, lid, foot]),
    ]


def _mushroom(h):
    hx, hy, hz = h
    # Low white dome cap on a thick short stem.
    cap = _revolve(
        [(0, 0), (hx, 0), (0.9 * hx, 0.45 * hz), (0.55 * hx, 0.85 * hz), (0, hz)], sections=16
    )
    cap.apply_translation([0, 0, -0.1 * hz])
    cap.apply_scale([1, hy / hx, 1])
    stem = _cyl_z(0.55 * hy, 1.0 * hz, (0, 0, -0.5 * hz), 12)
    gills = _cyl_z(0.85 * hx, 0.05 * hz, (0, 0, -0.12 * hz), 16)
    return [
        _v((0.97, 0.95, 0.9), cap, roughness=0.5),
        _v((0.85, 0.8, 0.7), stem),
        _v((0.7, 0.6, 0.5), gills),
        _hull([cap, stem]),
    ]


def _grapes(h):
    hx, hy, hz = h
    # Triangular bunch of small purple berries (wide at -x), brown stalk at -x.
    r = hz * 0.6
    pts = []
    rows = [4, 3, 3, 2, 1]
    for i, nrow in enumerate(rows):
        x = -hx + r + 0.015 + i * 1.55 * r
        for j in range(nrow):
            y = (j - (nrow - 1) / 2) * 1.8 * r
            pts.append((x, y, -hz + r))
    top = [(-hx + r + 0.015 + 0.8 * r, y, -hz + 2.3 * r) for y in (-0.9 * r, 0.9 * r)]
    top.append((-hx + r + 0.015 + 2.3 * r, 0.0, -hz + 2.3 * r))
    berries = [_ellipsoid((r, r, r), p, 1) for p in pts + top]
    stalk = _cyl_z(0.003, 0.02, (-hx + 0.009, 0, -hz + 1.6 * r), 6, _z_to_x())
    col: RGB = (0.35, 0.08, 0.42)
    return [_v(col, b, roughness=0.3) for b in berries] + [_v(BROWN, stalk), _hull(berries)]


def _donut(h):
    import trimesh
    hx, hy, hz = h
    minor = hz
    major = hx - minor
    dough = trimesh.creation.torus(major, minor, major_sections=20, minor_sections=8)
    icing = dough.copy()
    icing.apply_scale([1.04, 1.04, 1.1])
    v = icing.vertices.copy()
    v[:, 2] = np.maximum(v[:, 2], 0.15 * hz)  # icing only covers the top half
    icing.vertices = v
    return [
        _v((0.78, 0.52, 0.27), dough),
        _v((1.0, 0.45, 0.7), icing, roughness=0.3),
        _hull([dough, icing]),
    ]


def _marker(h):
    hx, hy, hz = h
    body = _cyl_z(hy, 1.5 * hx, (-0.2 * hx, 0, 0), 10, _z_to_x())
    cap = _cyl_z(1.05 * hy, 0.5 * hx, (0.72 * hx, 0, 0), 10, _z_to_x())
    label = _cyl_z(1.02 * hy, 0.5 * hx, (-0.3 * hx, 0, 0), 10, _z_to_x())
    return [_v((0.06, 0.06, 0.06), body), _v(RED, cap), _v(WHITE, label), _hull([body, cap])]


def _pepper(h):
    hx, hy, hz = h
    # Bell pepper: four tall lobes around z, green stem on top.
    lobes = [
        _ellipsoid(
            (0.62 * hx, 0.62 * hy, 0.85 * hz),
            (0.38 * hx * np.cos(a), 0.38 * hy * np.sin(a), -0.12 * hz),
        )
        for a in np.linspace(np.pi / 4, 2 * np.pi + np.pi / 4, 4, endpoint=False)
    ]
    shoulder = _ellipsoid((0.35 * hx, 0.35 * hy, 0.15 * hz), (0, 0, 0.68 * hz), 1)
    stem = _cyl_z(0.005, 0.25 * hz, (0, 0, 0.85 * hz), 6)
    return [_v((0.8, 0.04, 0.03), m, roughness=0.2) for m in lobes] + [
        _v(LEAF, shoulder),
        _v(LEAF, stem),
        _hull([*lobes, shoulder, stem]),
    ]


def _potato(h):
    import trimesh
    hx, hy, hz = h
    m = trimesh.creation.icosphere(subdivisions=2)
    # Deterministic low-frequency bumps make it read as lumpy rather than as an egg.
    v = m.vertices
    bump = (
        1
        + 0.08 * np.sin(3 * v[:, 0] + 1) * np.cos(4 * v[:, 1])
        + 0.05 * np.sin(5 * v[:, 2] + 2 * v[:, 0])
    )
    m.vertices = v * bump[:, None] * np.array([hx, hy, hz])
    spots = [
        _ellipsoid((0.004, 0.004, 0.002), (x * hx, y * hy, 0.93 * hz), 1)
        for x, y in ((-0.4, 0.2), (0.3, -0.3), (0.5, 0.35))
    ]
    return [_v((0.68, 0.5, 0.3), m, collide=True, roughness=0.9)] + [
        _v((0.4, 0.28, 0.15), s) for s in spots
    ]


def _champagne_glass(h):
    hx, hy, hz = h
    H = 2 * hz
    glass: RGB = (0.82, 0.88, 0.93)
    gl = {"roughness": 0.1, "metallic": 0.3}
    foot = _cyl_z(0.9 * hx, 0.04 * H, (0, 0, -hz + 0.02 * H), 20)
    stem = _cyl_z(0.1 * hx, 0.42 * H, (0, 0, -hz + 0.23 * H), 8)
    # Hollow flute bowl (shell of revolution) so the camera sees into it from above.
    z0, r, t = 0.42 * H, hx, 0.08 * hx
    prof = [
        (0, z0),
        (0.35 * r, z0 + 0.04 * H),
        (0.85 * r, z0 + 0.2 * H),
        (r, z0 + 0.4 * H),
        (r, H),
        (r - t, H),
        (r - t, z0 + 0.4 * H),
        (0.8 * r - t, z0 + 0.22 * H),
        (0.3 * r, z0 + 0.08 * H),
        (0, z0 + 0.08 * H),
    ]
    bowl = _revolve(prof, sections=20)
    bowl.apply_translation([0, 0, -hz])
    liquid = _cyl_z(0.9 * r, 0.02 * H, (0, 0, -hz + z0 + 0.3 * H), 16)
    return [
        _v(glass, foot, **gl),
        _v(glass, stem, **gl),
        _v(glass, bowl, **gl),
        _v((0.95, 0.82, 0.45), liquid, roughness=0.2),
        _hull([foot, stem, bowl]),
    ]


def _avocado(h):
    hx, hy, hz = h
    # Halved avocado lying cut-face up: pear-shaped dark skin, pale flesh, brown pit.
    skin = [
        _ellipsoid((0.6 * hx, hy, 2 * hz), (0.35 * hx, 0, hz)),
        _ellipsoid((0.5 * hx, 0.72 * hy, 1.7 * hz), (-0.45 * hx, 0, hz)),
    ]
    for m in skin:  # keep only the lower half (the cut avocado)
        v = m.vertices.copy()
        v[:, 2] = np.minimum(v[:, 2], hz)
        m.vertices = v
    flesh = [
        _ellipsoid((0.55 * hx, 0.9 * hy, 0.05 * hz), (0.35 * hx, 0, hz)),
        _ellipsoid((0.45 * hx, 0.64 * hy, 0.05 * hz), (-0.45 * hx, 0, hz)),
    ]
    pit = _ellipsoid((0.3 * hx, 0.5 * hy, 0.4 * hz), (0.3 * hx, 0, hz), 1)
    return (
        [_v((0.15, 0.25, 0.06), m) for m in skin]
        + [_v((0.78, 0.88, 0.35), m) for m in flesh]
        + [
            _v((0.42, 0.24, 0.1), pit, roughness=0.4),
            _hull(skin),
        ]
    )


def _watermelon_slice(h):
    hx, hy, hz = h
    # Flat triangular slice: red flesh, white/green rind along the arc at -x, black seeds.
    n = 10
    ang = np.linspace(-0.6, 0.6, n)
    R = 2 * hx
    apex = np.array([hx, 0.0])

    def wedge(radius: float, z0: float, z1: float) -> trimesh.Trimesh:
        import trimesh
        arc = np.stack([apex[0] - radius * np.cos(ang), radius * np.sin(ang)], 1)
        pts2 = np.vstack([apex, arc])
        pts = np.vstack([np.c_[pts2, np.full(len(pts2), z0)], np.c_[pts2, np.full(len(pts2), z1)]])
        return trimesh.convex.convex_hull(pts)

    rind = wedge(R, -hz, hz * 0.9)
    white = wedge(R * 0.93, -hz * 0.9, hz * 0.95)
    flesh = wedge(R * 0.88, -hz * 0.8, hz)
    seeds = [
        _ellipsoid((0.004, 0.0025, 0.001), (x * hx, y * hy, hz), 1)
        for x, y in (
            (-0.2, 0.3),
            (-0.2, -0.3),
            (0.1, 0.0),
            (-0.5, 0.0),
            (-0.45, 0.5),
            (-0.45, -0.5),
        )
    ]
    return [
        _v((0.1, 0.45, 0.12), rind, collide=True),
        _v((0.9, 0.95, 0.8), white),
        _v((0.92, 0.15, 0.2), flesh),
    ] + [_v((0.05, 0.05, 0.05), s) for s in seeds]


def _egg(h):
    hx, hy, hz = h
    # Egg profile of revolution about x: blunt end at -x, narrower end at +x.
    x = np.linspace(-1, 1, 11)
    r = np.sqrt(np.clip(1 - x**2, 0, 1)) * (1 - 0.18 * x)
    body = _revolve(np.stack([r * hy, x * hx], 1), sections=16, axis_x=True)
    body.apply_scale([1, 1, hz / hy])
    return [_v((0.97, 0.95, 0.9), body, collide=True, roughness=0.4)]


def _hamburger(h):
    hx, hy, hz = h
    H = 2 * hz
    r = hx

    def disc(rad: float, z0: float, z1: float) -> trimesh.Trimesh:
        return _cyl_z(rad, z1 - z0, (0, 0, -hz + (z0 + z1) / 2), 16)

    bun_lo = disc(0.92 * r, 0, 0.22 * H)
    patty = disc(0.97 * r, 0.22 * H, 0.42 * H)
    cheese = _box(
        (0.82 * r, 0.82 * r, 0.03 * H), (0, 0, -hz + 0.44 * H), _rot([0, 0, 1], np.pi / 4)
    )
    lettuce = disc(r, 0.46 * H, 0.52 * H)
    dome = _revolve(
        [(0, 0), (0.95 * r, 0), (0.9 * r, 0.2 * H), (0.6 * r, 0.42 * H), (0, 0.48 * H)], sections=16
    )
    dome.apply_translation([0, 0, -hz + 0.52 * H])
    seeds = [
        _ellipsoid(
            (0.004, 0.0025, 0.0015), (0.45 * r * np.cos(a), 0.45 * r * np.sin(a), -hz + 0.93 * H), 1
        )
        for a in np.linspace(0, 2 * np.pi, 6, endpoint=False)
    ]
    bun: RGB = (0.85, 0.55, 0.22)
    return (
        [
            _v(bun, bun_lo),
            _v((0.3, 0.15, 0.07), patty),
            _v((1.0, 0.8, 0.1), cheese),
            _v((0.3, 0.7, 0.15), lettuce),
            _v(bun, dome, roughness=0.5),
        ]
        + [_v((0.98, 0.95, 0.85), s) for s in seeds]
        + [_hull([bun_lo, patty, lettuce, dome])]
    )


def _rubber_duck(h):
    hx, hy, hz = h
    body = _ellipsoid((0.75 * hx, hy, 0.6 * hz), (-0.2 * hx, 0, -0.35 * hz))
    tail = _ellipsoid(
        (0.2 * hx, 0.4 * hy, 0.25 * hz), (-0.78 * hx, 0, -0.05 * hz), 1, _rot([0, 1, 0], -0.5)
    )
    head = _ellipsoid((0.38 * hx, 0.6 * hy, 0.42 * hz), (0.38 * hx, 0, 0.5 * hz))
    beak = _ellipsoid((0.22 * hx, 0.3 * hy, 0.12 * hz), (0.8 * hx, 0, 0.42 * hz), 1)
    eyes = [
        _ellipsoid((0.004, 0.003, 0.004), (0.55 * hx, s * 0.38 * hy, 0.65 * hz), 1) for s in (-1, 1)
    ]
    duck: RGB = (1.0, 0.85, 0.0)
    return [_v(duck, m, roughness=0.3) for m in (body, tail, head)] + [
        _v((1.0, 0.45, 0.0), beak),
        *[_v((0.02, 0.02, 0.02), e) for e in eyes],
        _hull([body, tail, head, beak]),
    ]


def _mug(h):
    import trimesh
    hx, hy, hz = h
    r = hy
    H = 2 * hz
    t = 0.12 * r
    cx = -hx + r  # body centre; handle sticks out towards +x
    prof = [(0, 0), (r, 0), (r, H), (r - t, H), (r - t, 0.12 * H), (0, 0.12 * H)]
    body = _revolve(prof, sections=20)
    body.apply_translation([cx, 0, -hz])
    inner = _cyl_z(r - t, 0.01, (cx, 0, -hz + 0.13 * H), 16)
    handle = trimesh.creation.torus(0.32 * H, 0.1 * r, major_sections=14, minor_sections=6)
    handle.apply_transform(_rot([1, 0, 0], np.pi / 2))
    handle.apply_scale([0.9, 1, 1])
    handle.apply_translation([cx + r, 0, 0])
    # Keep only the outer half of the ring so it does not poke into the cup.
    v = handle.vertices.copy()
    v[:, 0] = np.maximum(v[:, 0], cx + r - 0.2 * t)
    handle.vertices = v
    blue: RGB = (0.12, 0.32, 0.82)
    return [
        _v(blue, body, roughness=0.3),
        _v((0.06, 0.14, 0.4), inner),
        _v(blue, handle, roughness=0.3),
        _hull([_cyl_z(r, H, (cx, 0, 0), 16)]),
        _hull([handle]),
    ]


# name -> (recipe, bottom-flattening fraction used to keep it from rolling)
_RECIPES: dict[str, tuple[Callable[[tuple[float, float, float]], list[_Part]], float]] = {
    "carrot": (_carrot, 0.12),
    "eggplant": (_eggplant, 0.12),
    "banana": (_banana, 0.15),
    "corn": (_corn, 0.12),
    "cucumber": (_cucumber, 0.12),
    "lemon": (_lemon, 0.1),
    "tomato": (_tomato, 0.12),
    "sponge": (_sponge, 0.0),
    "cube": (_cube, 0.0),
    "orange": (_orange, 0.1),
    "bread": (_bread, 0.0),
    "can": (_can, 0.0),
    "mushroom": (_mushroom, 0.0),
    "grapes": (_grapes, 0.12),
    "donut": (_donut, 0.15),
    "marker": (_marker, 0.15),
    "pepper": (_pepper, 0.12),
    "potato": (_potato, 0.12),
    "champagne glass": (_champagne_glass, 0.0),
    "avocado": (_avocado, 0.35),
    "watermelon slice": (_watermelon_slice, 0.0),
    "egg": (_egg, 0.12),
    "hamburger": (_hamburger, 0.0),
    "rubber duck": (_rubber_duck, 0.1),
    "mug": (_mug, 0.0),
}


# --------------------------------------------------------------------------------------
# Receptacle recipes (origin at the bottom centre after fitting)
# --------------------------------------------------------------------------------------
_PLATE_RGB: dict[str, RGB] = {
    "plate": (0.95, 0.95, 0.93),
    "blue plate": (0.15, 0.35, 0.85),
    "green plate": (0.2, 0.65, 0.25),
    "red plate": (0.85, 0.12, 0.1),
    "yellow plate": (0.98, 0.85, 0.2),
    "pink plate": (1.0, 0.55, 0.75),
    "black plate": (0.1, 0.1, 0.1),
    "bowl": (0.95, 0.95, 0.93),
    "blue bowl": (0.15, 0.35, 0.85),
    "orange bowl": (1.0, 0.5, 0.1),
    "tray": (0.55, 0.33, 0.15),
    "metal tray": (0.6, 0.62, 0.65),
    "basket": (0.62, 0.42, 0.2),
    "towel": (0.55, 0.75, 0.95),
    "red towel": (0.8, 0.12, 0.12),
    "placemat": (0.45, 0.2, 0.6),
    "cutting board": (0.88, 0.72, 0.5),
}


def _shade(rgb: RGB, f: float) -> RGB:
    return tuple(float(np.clip(c * f, 0, 1)) for c in rgb)  # type: ignore[return-value]


def _round_receptacle(spec: PlateSpec, rgb: RGB) -> list[_Part]:
    import trimesh
    hx, _, hz = spec.half_size
    H = 2 * hz
    R = hx
    floor = spec.surface_height
    if spec.kind == "plate":
        inner = 0.72 * R  # flat floor radius; rim rises gently outside it
        prof = [
            (0, 0),
            (0.6 * R, 0),
            (0.78 * R, 0.5 * H),
            (R, H),
            (0.96 * R, H),
            (inner, floor),
            (0, floor),
        ]
    else:  # bowl
        inner = 0.5 * R
        prof = [
            (0, 0),
            (0.45 * R, 0),
            (0.85 * R, 0.45 * H),
            (R, H),
            (0.93 * R, H),
            (0.8 * R, 0.5 * H),
            (inner, floor),
            (0, floor),
        ]
    body = _revolve(prof, sections=28)
    wall_pts = np.asarray(prof[2:-1])  # outer/inner wall profile points
    parts = [_v(rgb, body, roughness=0.35)]
    # A slightly darker inner floor disc gives depth cues in the top-down view.
    parts.append(_v(_shade(rgb, 0.88), _cyl_z(inner, 0.001, (0, 0, floor + 0.0005), 24)))
    parts.append(
        _Part(_cyl_z(inner + 0.005, floor, (0, 0, floor / 2), 16), None, visual=False, collide=True)
    )
    # Rim collision: one convex hull per angular sector of the (thin) wall.
    n = 16
    for i in range(n):
        a0, a1 = 2 * np.pi * i / n, 2 * np.pi * (i + 1) / n
        pts = [(r * np.cos(a), r * np.sin(a), z) for a in (a0, a1) for r, z in wall_pts]
        pts += [(inner * np.cos(a), inner * np.sin(a), 0.0) for a in (a0, a1)]
        parts.append(
            _Part(trimesh.convex.convex_hull(np.asarray(pts)), None, visual=False, collide=True)
        )
    return parts


def _box_receptacle(spec: PlateSpec, rgb: RGB) -> list[_Part]:
    hx, hy, hz = spec.half_size
    H = 2 * hz
    floor = spec.surface_height
    t = 0.006 if spec.kind == "tray" else 0.005
    base = _box((hx, hy, floor / 2), (0, 0, floor / 2))
    walls = [_box((hx, t / 2, H / 2), (0, s * (hy - t / 2), H / 2)) for s in (-1, 1)] + [
        _box((t / 2, hy - t, H / 2), (s * (hx - t / 2), 0, H / 2)) for s in (-1, 1)
    ]
    dark = _shade(rgb, 0.8)
    metal = {"roughness": 0.3, "metallic": 0.7} if spec.name == "metal tray" else {}
    parts = [_v(rgb, base, collide=True, **metal)] + [
        _v(dark, w, collide=True, **metal) for w in walls
    ]
    if spec.kind == "basket":
        # Horizontal weave bands on the walls.
        for z in (0.3 * H, 0.65 * H):
            for s in (-1, 1):
                parts.append(
                    _v(
                        _shade(rgb, 0.6),
                        _box((hx * 1.002, 0.001, 0.06 * H), (0, s * (hy + 0.0005), z)),
                    )
                )
                parts.append(
                    _v(
                        _shade(rgb, 0.6),
                        _box((0.001, hy * 1.002, 0.06 * H), (s * (hx + 0.0005), 0, z)),
                    )
                )
    return parts


def _flat_receptacle(spec: PlateSpec, rgb: RGB) -> list[_Part]:
    hx, hy, hz = spec.half_size
    top = 2 * hz - _DECAL  # body top; decals fill the last _DECAL up to 2 * hz

    def decal(half_xy: tuple[float, float], xy: tuple[float, float]) -> trimesh.Trimesh:
        return _box((*half_xy, _DECAL), (*xy, top))  # spans [top - _DECAL, top + _DECAL]

    if spec.kind == "board":
        # Board with a narrower handle tab at +x and a dark hole through the tab.
        bx = 0.85 * hx
        board = _box((bx, hy, top / 2), (bx - hx, 0, top / 2))
        tab = _box((hx - bx, 0.3 * hy, top / 2), (bx, 0, top / 2))
        hole = _cyl_z(0.4 * (hx - bx), 2 * _DECAL, (bx, 0, top), 12)
        return [
            _v(rgb, board, collide=True, roughness=0.8),
            _v(rgb, tab, collide=True, roughness=0.8),
            _v((0.3, 0.2, 0.1), hole),
        ]
    parts = [_v(rgb, _box((hx, hy, top / 2), (0, 0, top / 2)), collide=True, roughness=0.95)]
    if spec.kind == "towel":
        # White stripes across the short side read as cloth rather than as a tile.
        for x in (-0.6 * hx, 0.6 * hx):
            parts.append(_v((0.97, 0.97, 0.97), decal((0.07 * hx, hy), (x, 0))))
        parts.append(_v(_shade(rgb, 0.75), decal((hx, 0.004), (0, 0.2 * hy))))
    else:  # mat: light border
        light = _shade(rgb, 1.8)
        for s in (-1, 1):
            parts.append(_v(light, decal((hx, 0.06 * hy), (0, s * 0.94 * hy))))
            parts.append(_v(light, decal((0.06 * hx, hy), (s * 0.94 * hx, 0))))
    return parts


# --------------------------------------------------------------------------------------
# Geometry assembly, caching and actor building
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Geometry:
    """Resolved geometry: (mesh file, rgb, roughness, metallic) visuals and collision hulls."""

    visuals: tuple[tuple[str, RGB, float, float], ...]
    collisions: tuple[str, ...]
    collision_volume: float
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]]
    triangles: int


def _cache_dir() -> Path:
    root = os.environ.get("VLA_GROUNDER_MESH_CACHE")
    if root:
        return Path(root)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "vla_grounder" / "meshes"


def _write_mesh(mesh: trimesh.Trimesh, smooth: bool) -> str:
    """Write ``mesh`` as OBJ into the cache (content-addressed, atomic) and return its path."""
    import trimesh
    if smooth:
        # Split vertices at sharp creases so boxes stay faceted while spheres shade smoothly.
        mesh = mesh.smooth_shaded
    data = trimesh.exchange.obj.export_obj(
        mesh, include_normals=smooth, include_color=False, include_texture=False
    )
    digest = hashlib.sha1(data.encode()).hexdigest()[:20]
    path = _cache_dir() / f"{digest}.obj"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(data)
        os.replace(tmp, path)  # atomic: parallel env workers may race here
    return str(path)


def _resolve(parts: list[_Part]) -> _Geometry:
    visuals, collisions, volume, tris = [], [], 0.0, 0
    for p in parts:
        if p.visual:
            assert p.rgb is not None
            visuals.append((_write_mesh(p.mesh, smooth=True), p.rgb, p.roughness, p.metallic))
            tris += len(p.mesh.faces)
        if p.collide:
            hull = p.mesh.convex_hull
            volume += float(hull.volume)
            collisions.append(_write_mesh(hull, smooth=False))
    lo = np.min([p.mesh.bounds[0] for p in parts], axis=0)
    hi = np.max([p.mesh.bounds[1] for p in parts], axis=0)
    return _Geometry(tuple(visuals), tuple(collisions), volume, (tuple(lo), tuple(hi)), tris)


@cache
def object_geometry(spec: ObjectSpec) -> _Geometry:
    """Build (once per process) and cache the meshes of ``spec``; exposes bounds/triangles."""
    if spec.name not in _RECIPES:
        raise ValueError(f"no recipe for object {spec.name!r}; known: {sorted(_RECIPES)}")
    recipe, flat = _RECIPES[spec.name]
    parts = recipe(spec.half_size)
    _flatten_bottom(parts, flat)
    _fit(parts, spec.half_size)
    return _resolve(parts)


@cache
def plate_geometry(spec: PlateSpec) -> _Geometry:
    """Build (once per process) and cache the meshes of receptacle ``spec``."""
    rgb = _PLATE_RGB.get(spec.name, (0.9, 0.9, 0.9))
    if spec.kind in ("plate", "bowl"):
        parts = _round_receptacle(spec, rgb)
    elif spec.kind in ("tray", "basket"):
        parts = _box_receptacle(spec, rgb)
    elif spec.kind in ("towel", "mat", "board"):
        parts = _flat_receptacle(spec, rgb)
    else:
        raise ValueError(f"unknown receptacle kind {spec.kind!r}")
    _fit(parts, spec.half_size)
    for p in parts:  # origin at the bottom centre
        p.mesh.apply_translation([0, 0, spec.half_size[2]])
    return _resolve(parts)


def _physx_material() -> PhysxMaterial:
    from sapien.physx import PhysxMaterial
    return PhysxMaterial(static_friction=1.0, dynamic_friction=1.0, restitution=0.0)


def _add_geometry(builder, geom: _Geometry, density: float) -> None:
    import sapien
    mat = _physx_material()
    for path in geom.collisions:
        builder.add_convex_collision_from_file(path, material=mat, density=density)
    for path, rgb, rough, metal in geom.visuals:
        builder.add_visual_from_file(
            path,
            material=sapien.render.RenderMaterial(
                base_color=[*rgb, 1.0], roughness=rough, metallic=metal
            ),
        )


def build_object(scene, spec: ObjectSpec, name: str, initial_pose=None, kinematic: bool = False):
    """Build ``spec`` as an actor in a ManiSkillScene and return the ManiSkill ``Actor``.

    Args:
        scene: the ManiSkillScene (``self.scene`` inside a ``BaseEnv``).
        spec: the object to build.
        name: unique actor name.
        initial_pose: ``sapien.Pose``/``Pose``; defaults to resting on ``z = 0``.
        kinematic: build a kinematic (not simulated) actor instead of a dynamic one.
    """
    import sapien
    geom = object_geometry(spec)
    builder = scene.create_actor_builder()
    # Density from hull volume so the built mass equals spec.mass.
    _add_geometry(builder, geom, density=spec.mass / geom.collision_volume)
    builder.initial_pose = (
        initial_pose if initial_pose is not None else sapien.Pose(p=[0, 0, spec.half_size[2]])
    )
    return builder.build_kinematic(name=name) if kinematic else builder.build(name=name)


def build_plate(scene, spec: PlateSpec, name: str, initial_pose=None, kinematic: bool = True):
    """Build receptacle ``spec`` and return the ManiSkill ``Actor``.

    The origin is the bottom centre: placed at ``z = table_z`` the receptacle rests on the
    table, its rim top is at ``table_z + 2 * half_size[2]`` and objects placed on it rest at
    ``table_z + spec.surface_height``.  Kinematic by default (movable with ``set_pose``,
    not pushed by the robot); pass ``kinematic=False`` for a light (~150 g) dynamic plate.
    """
    import sapien
    geom = plate_geometry(spec)
    builder = scene.create_actor_builder()
    _add_geometry(builder, geom, density=0.15 / geom.collision_volume)
    builder.initial_pose = initial_pose if initial_pose is not None else sapien.Pose()
    return builder.build_kinematic(name=name) if kinematic else builder.build(name=name)
