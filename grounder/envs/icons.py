"""Procedural concept icons for the seven VL-Think "put carrot on the <concept> board" tasks.

Every icon is drawn with PIL primitives only (no downloads, no font files, no text): the
returned RGB square is the top face of one of the three flat boards in the scene.

Design constraint: the policy camera is 128x128 px and a board face covers only ~20-30 px of
it, so each pictogram is bold, thick-stroked, high-contrast and fills most of the face, and
the concepts of one task differ in colour *and* silhouette wherever the real-world symbol
allows it.  Icons are rendered on a supersampled canvas and downsampled with LANCZOS, which
gives clean anti-aliasing at small sizes.  Rendering is fully deterministic.

Run ``python -m grounder.envs.icon_sheets --out OUT_DIR`` to write contact sheets for visual checks.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from PIL import Image, ImageDraw, ImageFont

__all__ = [
    "COLOURS",
    "TASKS",
    "Concept",
    "VOCABULARY",
    "concepts",
    "contact_sheet",
    "draw_concept",
    "get_concept",
]

RGB = tuple[int, int, int]
Point = tuple[float, float]

# Named colours.  The first eight are the Color-task vocabulary; they are chosen to be far
# apart in RGB (the closest pair, orange/yellow, still differs by ~40 grey levels on average)
# so that a plain board of each stays tellable at 24 px under simulator lighting.
COLOURS: dict[str, RGB] = {
    "red": (215, 25, 30),
    "green": (25, 155, 55),
    "blue": (25, 75, 215),
    "yellow": (255, 220, 0),
    "orange": (245, 115, 0),
    "purple": (125, 35, 165),
    "pink": (235, 80, 160),
    "brown": (115, 65, 25),
    "white": (250, 250, 250),
    "black": (20, 20, 20),
    "grey": (128, 128, 128),
}
_COLOUR_TASK_COLOURS = ("red", "green", "blue", "yellow", "orange", "purple", "pink", "brown")

TASKS: tuple[str, ...] = (
    "arrow",
    "color",
    "laundry",
    "public_info",
    "shape",
    "traffic",
    "weather",
)

# Shape concepts have no intrinsic colour; this one is used when draw_concept gets none.
DEFAULT_SHAPE_COLOUR = "blue"

# Private palette for the pictograms (kept apart from COLOURS, which is task vocabulary).
_FACE: RGB = (246, 246, 242)  # light board face
_FRAME: RGB = (185, 185, 185)  # thin frame so the board edge is visible on a light table
_INK: RGB = (20, 20, 20)
_WHITE: RGB = (255, 255, 255)
_RED: RGB = (215, 25, 30)
_SIGN_BLUE: RGB = (20, 80, 200)
_SIGN_GREEN: RGB = (20, 150, 70)
_AMBER: RGB = (250, 195, 0)

_MIN_CANVAS = 512  # supersampled canvas side (px) for small outputs
_MAX_SUPERSAMPLE_CANVAS = 2048


@dataclass(frozen=True)
class Concept:
    """One board concept of a VL-Think task.

    Attributes:
        task: task key, one of :data:`TASKS`.
        name: the word(s) used in the benchmark instruction, e.g. ``'stop'``.
        colour: dominant colour as a human would say it; ``''`` for shape concepts, whose
            colour is chosen per episode and passed to :func:`draw_concept`.
        shape: outline / overall shape word, e.g. ``'octagon'``.
        description: short visual description that avoids the concept name (except in the
            color task, where the name *is* the visual property), used for oracle commands
            such as ``'put carrot on the red octagon with a white rim'``.
    """

    task: str
    name: str
    colour: str
    shape: str
    description: str


# --------------------------------------------------------------------------------------
# Drawing helpers.  All coordinates are in unit face space: (0, 0) top-left, (1, 1)
# bottom-right, so icons are resolution independent.
# --------------------------------------------------------------------------------------


class _Pen:
    """Thin wrapper around ImageDraw that takes unit coordinates and unit stroke widths."""

    def __init__(self, image: Image.Image) -> None:
        self.draw = ImageDraw.Draw(image)
        self.s = float(image.width)

    def _xy(self, pts: Sequence[Point]) -> list[Point]:
        return [(x * self.s, y * self.s) for x, y in pts]

    def _w(self, width: float) -> int:
        return max(1, round(width * self.s))

    def _box(self, x0: float, y0: float, x1: float, y1: float) -> list[float]:
        return [x0 * self.s, y0 * self.s, x1 * self.s, y1 * self.s]

    def poly(self, pts: Sequence[Point], fill: RGB) -> None:
        self.draw.polygon(self._xy(pts), fill=fill)

    def disc(self, cx: float, cy: float, r: float, fill: RGB) -> None:
        self.draw.ellipse(self._box(cx - r, cy - r, cx + r, cy + r), fill=fill)

    def rect(
        self, x0: float, y0: float, x1: float, y1: float, fill: RGB, radius: float = 0.0
    ) -> None:
        box = self._box(x0, y0, x1, y1)
        if radius > 0:
            self.draw.rounded_rectangle(box, radius=radius * self.s, fill=fill)
        else:
            self.draw.rectangle(box, fill=fill)

    def ring(self, cx: float, cy: float, r: float, width: float, fill: RGB) -> None:
        """Circle outline whose stroke is centred on radius ``r``."""
        ro = r + width / 2
        self.draw.ellipse(self._box(cx - ro, cy - ro, cx + ro, cy + ro), outline=fill,
                          width=self._w(width))

    def arc(
        self, cx: float, cy: float, r: float, start: float, end: float, width: float, fill: RGB
    ) -> None:
        """Arc centred on radius ``r``; angles in degrees, clockwise from 3 o'clock (PIL)."""
        ro = r + width / 2
        self.draw.arc(self._box(cx - ro, cy - ro, cx + ro, cy + ro), start, end, fill=fill,
                      width=self._w(width))

    def line(self, pts: Sequence[Point], width: float, fill: RGB, closed: bool = False) -> None:
        """Thick polyline with round joints and round caps (reads better when downsampled)."""
        pts = list(pts)
        if closed:
            pts = pts + pts[:2]  # PIL only rounds joints between segments, so wrap around
        self.draw.line(self._xy(pts), fill=fill, width=self._w(width), joint="curve")
        if not closed:
            for x, y in (pts[0], pts[-1]):
                self.disc(x, y, width / 2, fill)


def _regular(n: int, cx: float, cy: float, r: float, rot: float = 0.0) -> list[Point]:
    """Vertices of a regular n-gon; ``rot=0`` puts the first vertex straight up."""
    out = []
    for i in range(n):
        a = math.radians(rot + 360.0 * i / n)
        out.append((cx + r * math.sin(a), cy - r * math.cos(a)))
    return out


def _star(cx: float, cy: float, r_out: float, r_in: float, points: int = 5) -> list[Point]:
    """Vertices of a star polygon with its first point straight up."""
    out = []
    for i in range(2 * points):
        r = r_out if i % 2 == 0 else r_in
        a = math.pi * i / points
        out.append((cx + r * math.sin(a), cy - r * math.cos(a)))
    return out


def _rotate(pts: Sequence[Point], deg: float, c: Point = (0.5, 0.5)) -> list[Point]:
    """Rotate points clockwise (on screen, y down) by ``deg`` about ``c``."""
    a = math.radians(deg)
    ca, sa = math.cos(a), math.sin(a)
    return [
        (c[0] + (x - c[0]) * ca - (y - c[1]) * sa, c[1] + (x - c[0]) * sa + (y - c[1]) * ca)
        for x, y in pts
    ]


def _scale(pts: Sequence[Point], k: float, c: Point) -> list[Point]:
    return [(c[0] + (x - c[0]) * k, c[1] + (y - c[1]) * k) for x, y in pts]


def _fit(pts: Sequence[Point], box: tuple[float, float, float, float]) -> list[Point]:
    """Uniformly scale and centre points into ``box`` = (x0, y0, x1, y1)."""
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    w, h = max(xs) - min(xs), max(ys) - min(ys)
    k = min((box[2] - box[0]) / w, (box[3] - box[1]) / h)
    ox = (box[0] + box[2]) / 2 - k * (min(xs) + max(xs)) / 2
    oy = (box[1] + box[3]) / 2 - k * (min(ys) + max(ys)) / 2
    return [(ox + k * x, oy + k * y) for x, y in pts]


def _bar(p0: Point, p1: Point, width: float) -> list[Point]:
    """Rectangle of the given width along the segment p0-p1 (square ends)."""
    dx, dy = p1[0] - p0[0], p1[1] - p0[1]
    n = math.hypot(dx, dy)
    ox, oy = -dy / n * width / 2, dx / n * width / 2
    return [(p0[0] + ox, p0[1] + oy), (p1[0] + ox, p1[1] + oy),
            (p1[0] - ox, p1[1] - oy), (p0[0] - ox, p0[1] - oy)]


def _heart(box: tuple[float, float, float, float]) -> list[Point]:
    """Classic parametric heart curve fitted into ``box``."""
    pts = []
    for i in range(120):
        t = 2 * math.pi * i / 120
        x = 16 * math.sin(t) ** 3
        y = -(13 * math.cos(t) - 5 * math.cos(2 * t) - 2 * math.cos(3 * t) - math.cos(4 * t))
        pts.append((x, y))
    return _fit(pts, box)


def _cloud(pen: _Pen, cx: float, cy: float, s: float, fill: RGB) -> None:
    """Cartoon cloud (flat base, three puffs) centred on (cx, cy), roughly 0.8*s wide."""
    pen.rect(cx - 0.38 * s, cy - 0.02 * s, cx + 0.38 * s, cy + 0.2 * s, fill, radius=0.1 * s)
    pen.disc(cx - 0.2 * s, cy + 0.0 * s, 0.17 * s, fill)
    pen.disc(cx + 0.04 * s, cy - 0.08 * s, 0.25 * s, fill)
    pen.disc(cx + 0.25 * s, cy + 0.04 * s, 0.15 * s, fill)


def _sun(pen: _Pen, cx: float, cy: float, r: float, fill: RGB, rays: int = 8) -> None:
    """Disc with thick radial rays."""
    pen.disc(cx, cy, r, fill)
    for i in range(rays):
        a = 2 * math.pi * i / rays
        p0 = (cx + 1.45 * r * math.cos(a), cy + 1.45 * r * math.sin(a))
        p1 = (cx + 2.05 * r * math.cos(a), cy + 2.05 * r * math.sin(a))
        pen.line([p0, p1], 0.36 * r, fill)


def _cross_out(pen: _Pen, x0: float = 0.14, y0: float = 0.14, x1: float = 0.86,
               y1: float = 0.86) -> None:
    """Red diagonal X used by the laundry "do not ..." symbols (red so it reads at 24 px)."""
    pen.line([(x0, y0), (x1, y1)], 0.085, _RED)
    pen.line([(x1, y0), (x0, y1)], 0.085, _RED)


def _prohibition(pen: _Pen, inner: RGB, r: float = 0.43, ring: float = 0.085) -> None:
    """Red ring around an ``inner`` disc (the slash is drawn by the caller, after content)."""
    pen.disc(0.5, 0.5, r, _RED)
    pen.disc(0.5, 0.5, r - ring, inner)


def _slash(pen: _Pen, r: float = 0.43, ring: float = 0.085) -> None:
    """Red top-left to bottom-right slash inside a prohibition ring."""
    k = (r - ring / 2) / math.sqrt(2)
    pen.poly(_bar((0.5 - k, 0.5 - k), (0.5 + k, 0.5 + k), ring), _RED)


# --------------------------------------------------------------------------------------
# Registry.  Each icon is a function (pen, fill) -> None; ``fill`` is only meaningful for
# shape concepts, whose colour is chosen per episode.
# --------------------------------------------------------------------------------------

_Drawer = Callable[[_Pen, RGB], None]
_REGISTRY: dict[str, list[tuple[Concept, _Drawer]]] = {t: [] for t in TASKS}


def _icon(task: str, name: str, colour: str, shape: str, description: str
          ) -> Callable[[_Drawer], _Drawer]:
    """Decorator registering a drawer together with its :class:`Concept` (definition order
    is vocabulary order)."""

    def deco(fn: _Drawer) -> _Drawer:
        _REGISTRY[task].append((Concept(task, name, colour, shape, description), fn))
        return fn

    return deco


# ---- arrow --------------------------------------------------------------------------
# Each direction also gets its own colour: rotations alone already differ strongly in
# pixels, and the colour gives oracle commands a description that does not name the
# direction ("the green arrow").

_ARROW_UP: list[Point] = [(0.5, 0.1), (0.87, 0.49), (0.64, 0.49), (0.64, 0.9), (0.36, 0.9),
                          (0.36, 0.49), (0.13, 0.49)]


def _arrow(deg: float, colour: str) -> _Drawer:
    def draw(pen: _Pen, fill: RGB) -> None:
        pen.poly(_rotate(_ARROW_UP, deg), COLOURS[colour])

    return draw


for _name, _deg, _col in (("up", 0, "blue"), ("down", 180, "orange"), ("left", 270, "green"),
                          ("right", 90, "purple")):
    _icon("arrow", _name, _col, "arrow", f"{_col} arrow")(_arrow(_deg, _col))


# ---- color --------------------------------------------------------------------------
# Plain fill; the thin light border is drawn by draw_concept (see _draw_face).

def _plain(colour: str) -> _Drawer:
    def draw(pen: _Pen, fill: RGB) -> None:
        pen.rect(0, 0, 1, 1, COLOURS[colour])

    return draw


for _col in _COLOUR_TASK_COLOURS:
    _icon("color", _col, _col, "square", f"plain {_col} board")(_plain(_col))
del _name, _deg, _col  # registration loop variables, not part of the module's namespace


# ---- shape --------------------------------------------------------------------------
# Filled silhouettes in the per-episode colour on a white face.  Each shape is sized to
# fill the face; polygons that could blur into a disc at 24 px (hexagon, pentagon) are
# oriented so their flat edges/corners differ from the circle and from each other.

@_icon("shape", "circle", "", "circle", "round disc")
def _shape_circle(pen: _Pen, fill: RGB) -> None:
    pen.disc(0.5, 0.5, 0.42, fill)


@_icon("shape", "square", "", "square", "block with four equal sides")
def _shape_square(pen: _Pen, fill: RGB) -> None:
    pen.rect(0.11, 0.11, 0.89, 0.89, fill)


@_icon("shape", "rectangle", "", "rectangle", "long flat bar")
def _shape_rectangle(pen: _Pen, fill: RGB) -> None:
    pen.rect(0.07, 0.31, 0.93, 0.69, fill)


@_icon("shape", "triangle", "", "triangle", "three-cornered figure pointing upwards")
def _shape_triangle(pen: _Pen, fill: RGB) -> None:
    pen.poly([(0.5, 0.09), (0.92, 0.86), (0.08, 0.86)], fill)


@_icon("shape", "star", "", "star", "five-pointed figure")
def _shape_star(pen: _Pen, fill: RGB) -> None:
    pen.poly(_star(0.5, 0.54, 0.46, 0.19), fill)


@_icon("shape", "heart", "", "heart", "valentine symbol")
def _shape_heart(pen: _Pen, fill: RGB) -> None:
    pen.poly(_heart((0.08, 0.12, 0.92, 0.88)), fill)


@_icon("shape", "diamond", "", "diamond", "rhombus standing on one corner")
def _shape_diamond(pen: _Pen, fill: RGB) -> None:
    pen.poly([(0.5, 0.06), (0.84, 0.5), (0.5, 0.94), (0.16, 0.5)], fill)


@_icon("shape", "pentagon", "", "pentagon", "five-sided polygon")
def _shape_pentagon(pen: _Pen, fill: RGB) -> None:
    pen.poly(_regular(5, 0.5, 0.56, 0.46), fill)


@_icon("shape", "hexagon", "", "hexagon", "wide six-sided polygon with flat top and bottom")
def _shape_hexagon(pen: _Pen, fill: RGB) -> None:
    # Stretched sideways: a regular hexagon is within ~4 grey levels of the disc at 24 px.
    pen.poly([(0.05, 0.5), (0.27, 0.18), (0.73, 0.18), (0.95, 0.5), (0.73, 0.82),
              (0.27, 0.82)], fill)


@_icon("shape", "cross", "", "cross", "plus sign")
def _shape_cross(pen: _Pen, fill: RGB) -> None:
    pen.rect(0.37, 0.1, 0.63, 0.9, fill)
    pen.rect(0.1, 0.37, 0.9, 0.63, fill)


@_icon("shape", "crescent", "", "crescent", "moon sickle")
def _shape_crescent(pen: _Pen, fill: RGB) -> None:
    pen.disc(0.5, 0.5, 0.41, fill)
    pen.disc(0.68, 0.4, 0.33, _FACE)  # bite out of the disc (frame is drawn afterwards)


@_icon("shape", "arrow", "", "arrow", "pointer aimed sideways")
def _shape_arrow(pen: _Pen, fill: RGB) -> None:
    pen.poly([(0.08, 0.37), (0.52, 0.37), (0.52, 0.16), (0.92, 0.5), (0.52, 0.84),
              (0.52, 0.63), (0.08, 0.63)], fill)


# ---- laundry ------------------------------------------------------------------------
# Care symbols in thick black outline; every "do not" variant gets a red X, so the
# permission is readable from colour alone while the base symbol carries the category.

_LW = 0.075  # laundry stroke width


def _tub(pen: _Pen, wave: bool = True) -> None:
    pen.line([(0.1, 0.3), (0.23, 0.8), (0.77, 0.8), (0.9, 0.3)], _LW, _INK)
    if wave:
        pts = [(0.17 + 0.66 * i / 40, 0.46 + 0.045 * math.sin(4 * math.pi * i / 40))
               for i in range(41)]
        pen.line(pts, 0.06, _INK)


def _triangle_outline(pen: _Pen) -> None:
    pen.line(_regular(3, 0.5, 0.58, 0.46), _LW, _INK, closed=True)


def _iron(pen: _Pen) -> None:
    nose = [(0.12 + 0.3 * (1 - math.cos(math.pi / 2 * i / 12)),
             0.76 - 0.32 * math.sin(math.pi / 2 * i / 12)) for i in range(13)]
    body = [(0.12, 0.76), (0.88, 0.76), (0.88, 0.44)] + nose[::-1][:-1]
    pen.line(body, _LW, _INK, closed=True)
    pen.line([(0.5, 0.44), (0.5, 0.26), (0.86, 0.26), (0.86, 0.44)], _LW, _INK)
    pen.disc(0.62, 0.61, 0.055, _INK)  # temperature dot


def _tumble(pen: _Pen) -> None:
    pen.line([(0.14, 0.14), (0.86, 0.14), (0.86, 0.86), (0.14, 0.86)], _LW, _INK, closed=True)
    pen.ring(0.5, 0.5, 0.24, _LW, _INK)


def _hand_in_tub(pen: _Pen) -> None:
    _tub(pen, wave=False)
    # Solid hand (palm + thumb + forearm) reaching into the tub: a big dark blob at 24 px.
    pen.poly([(0.62, 0.06), (0.8, 0.14), (0.66, 0.44), (0.5, 0.38)], _INK)  # forearm
    pen.rect(0.3, 0.36, 0.66, 0.66, _INK, radius=0.1)  # palm and fingers
    pen.line([(0.34, 0.42), (0.22, 0.3)], 0.08, _INK)  # thumb


def _filled_triangle(pen: _Pen) -> None:
    # Standard "do not bleach" is a black filled triangle crossed out; the fill also keeps it
    # far from "do not wash" / "do not tumble dry" at low resolution.
    pen.poly(_regular(3, 0.5, 0.58, 0.5), _INK)


def _dry_clean_circle(pen: _Pen) -> None:
    pen.ring(0.5, 0.5, 0.36, _LW * 1.2, _INK)


def _care_symbol(base: Callable[[_Pen], None], cross: tuple[float, ...] | None) -> _Drawer:
    """A laundry drawer: ``base``, then the red X over box ``cross`` (``None``: no X)."""

    def draw(pen: _Pen, fill: RGB) -> None:
        base(pen)
        if cross is not None:
            _cross_out(pen, *cross)

    return draw


# (name, shape, description, base symbol, box of the red X or None); table order is
# vocabulary order.
_LAUNDRY: tuple[tuple[str, str, str, Callable[[_Pen], None], tuple[float, ...] | None], ...] = (
    ("wash", "tub", "black bucket with a wavy water line", _tub, None),
    ("do not wash", "tub", "black bucket crossed out with a red X", _tub,
     (0.14, 0.2, 0.86, 0.88)),
    ("hand wash", "tub", "black bucket with a hand dipped into it", _hand_in_tub, None),
    ("bleach", "triangle", "empty black triangle", _triangle_outline, None),
    ("do not bleach", "triangle", "solid black triangle crossed out with a red X",
     _filled_triangle, (0.16, 0.3, 0.84, 0.9)),
    ("iron", "iron", "black flat-bottomed pressing tool with a handle", _iron, None),
    ("do not iron", "iron", "black flat-bottomed pressing tool crossed out with a red X", _iron,
     (0.14, 0.18, 0.86, 0.86)),
    ("tumble dry", "square", "black square with a circle inside", _tumble, None),
    ("do not tumble dry", "square", "black square with a circle inside crossed out with a red X",
     _tumble, (0.14, 0.14, 0.86, 0.86)),
    ("dry clean", "circle", "empty black circle", _dry_clean_circle, None),
)
for _name, _shape, _desc, _base, _cross in _LAUNDRY:
    _icon("laundry", _name, "black", _shape, _desc)(_care_symbol(_base, _cross))
del _name, _shape, _desc, _base, _cross  # registration loop variables


# ---- traffic ------------------------------------------------------------------------
# Vienna-convention style signs without text; each has a unique colour/silhouette pair.

@_icon("traffic", "stop", "red", "octagon", "red octagon with a white rim")
def _traffic_stop(pen: _Pen, fill: RGB) -> None:
    pen.poly(_regular(8, 0.5, 0.5, 0.46, rot=22.5), _RED)
    pen.poly(_regular(8, 0.5, 0.5, 0.41, rot=22.5), _WHITE)
    pen.poly(_regular(8, 0.5, 0.5, 0.37, rot=22.5), _RED)


@_icon("traffic", "yield", "red", "triangle",
       "white downward-pointing triangle with a thick red border")
def _traffic_yield(pen: _Pen, fill: RGB) -> None:
    tri = _regular(3, 0.5, 0.42, 0.5, rot=180)
    pen.poly(tri, _RED)
    pen.poly(_scale(tri, 0.6, (0.5, 0.42)), _WHITE)


@_icon("traffic", "no entry", "red", "circle", "red disc with a white horizontal bar")
def _traffic_no_entry(pen: _Pen, fill: RGB) -> None:
    pen.disc(0.5, 0.5, 0.43, _RED)
    pen.rect(0.18, 0.41, 0.82, 0.59, _WHITE)


@_icon("traffic", "no parking", "blue", "circle", "blue disc with a red ring and a red slash")
def _traffic_no_parking(pen: _Pen, fill: RGB) -> None:
    _prohibition(pen, _SIGN_BLUE)
    _slash(pen)


@_icon("traffic", "no u-turn", "white", "circle",
       "white disc with a red ring, a red slash and a black hook-shaped arrow")
def _traffic_no_u_turn(pen: _Pen, fill: RGB) -> None:
    _prohibition(pen, _WHITE)
    pen.line([(0.6, 0.72), (0.6, 0.46)], 0.08, _INK)
    pen.arc(0.5, 0.46, 0.1, 180, 360, 0.08, _INK)
    pen.line([(0.4, 0.46), (0.4, 0.56)], 0.08, _INK)
    pen.poly([(0.29, 0.56), (0.51, 0.56), (0.4, 0.7)], _INK)
    _slash(pen)


@_icon("traffic", "roundabout", "blue", "circle", "blue disc with a white ring of arrows")
def _traffic_roundabout(pen: _Pen, fill: RGB) -> None:
    pen.disc(0.5, 0.5, 0.43, _SIGN_BLUE)
    r, w = 0.2, 0.075
    for k in range(3):
        start = 120 * k - 80
        end = start + 80
        pen.arc(0.5, 0.5, r, start, end, w, _WHITE)
        e = math.radians(end)
        px, py = 0.5 + r * math.cos(e), 0.5 + r * math.sin(e)
        tx, ty = -math.sin(e), math.cos(e)  # clockwise tangent on screen
        nx, ny = math.cos(e), math.sin(e)
        pen.poly([(px + 0.11 * tx, py + 0.11 * ty), (px + 0.08 * nx, py + 0.08 * ny),
                  (px - 0.08 * nx, py - 0.08 * ny)], _WHITE)


@_icon("traffic", "one way", "blue", "rectangle", "wide blue rectangle with a white arrow")
def _traffic_one_way(pen: _Pen, fill: RGB) -> None:
    pen.rect(0.05, 0.27, 0.95, 0.73, _SIGN_BLUE, radius=0.03)
    pen.poly([(0.14, 0.44), (0.6, 0.44), (0.6, 0.34), (0.86, 0.5), (0.6, 0.66), (0.6, 0.56),
              (0.14, 0.56)], _WHITE)


@_icon("traffic", "pedestrian crossing", "blue", "square",
       "blue square with a white triangle and a black walking figure")
def _traffic_pedestrian(pen: _Pen, fill: RGB) -> None:
    pen.rect(0.1, 0.1, 0.9, 0.9, _SIGN_BLUE, radius=0.04)
    pen.poly([(0.5, 0.16), (0.86, 0.82), (0.14, 0.82)], _WHITE)
    pen.disc(0.53, 0.42, 0.05, _INK)
    pen.line([(0.52, 0.49), (0.48, 0.63)], 0.05, _INK)
    pen.line([(0.48, 0.63), (0.39, 0.77)], 0.045, _INK)
    pen.line([(0.48, 0.63), (0.58, 0.77)], 0.045, _INK)
    pen.line([(0.42, 0.57), (0.51, 0.52), (0.6, 0.6)], 0.04, _INK)
    pen.rect(0.2, 0.76, 0.8, 0.8, _INK)  # kerb line


@_icon("traffic", "danger", "red", "triangle",
       "white upward-pointing triangle with a red border and a black exclamation mark")
def _traffic_danger(pen: _Pen, fill: RGB) -> None:
    tri = _regular(3, 0.5, 0.58, 0.5)
    pen.poly(tri, _RED)
    pen.poly(_scale(tri, 0.62, (0.5, 0.58)), _WHITE)
    pen.rect(0.465, 0.42, 0.535, 0.64, _INK, radius=0.02)
    pen.disc(0.5, 0.71, 0.04, _INK)


@_icon("traffic", "railway crossing", "red", "cross", "red-and-white X-shaped cross")
def _traffic_railway(pen: _Pen, fill: RGB) -> None:
    a, b = (0.1, 0.22), (0.9, 0.78)
    c, d = (0.9, 0.22), (0.1, 0.78)
    pen.poly(_bar(a, b, 0.2), _RED)
    pen.poly(_bar(c, d, 0.2), _RED)
    pen.poly(_bar((0.15, 0.255), (0.85, 0.745), 0.1), _WHITE)
    pen.poly(_bar((0.85, 0.255), (0.15, 0.745), 0.1), _WHITE)


@_icon("traffic", "traffic lights", "black", "rectangle",
       "tall black box with red, amber and green lamps")
def _traffic_lights(pen: _Pen, fill: RGB) -> None:
    pen.rect(0.3, 0.05, 0.7, 0.95, _INK, radius=0.08)
    pen.disc(0.5, 0.21, 0.12, _RED)
    pen.disc(0.5, 0.5, 0.12, _AMBER)
    pen.disc(0.5, 0.79, 0.12, _SIGN_GREEN)


@_icon("traffic", "priority road", "yellow", "diamond", "yellow diamond with a white border")
def _traffic_priority(pen: _Pen, fill: RGB) -> None:
    outer = [(0.5, 0.05), (0.95, 0.5), (0.5, 0.95), (0.05, 0.5)]
    pen.poly(outer, (90, 90, 90))  # dark rim so the white border shows on a white board
    pen.poly(_scale(outer, 0.95, (0.5, 0.5)), _WHITE)
    pen.poly(_scale(outer, 0.7, (0.5, 0.5)), _AMBER)


# ---- public_info --------------------------------------------------------------------

@_icon("public_info", "toilet", "blue", "figures",
       "blue man and red woman figures side by side")
def _info_toilet(pen: _Pen, fill: RGB) -> None:
    man, woman = _SIGN_BLUE, _RED
    pen.disc(0.29, 0.2, 0.075, man)
    pen.rect(0.19, 0.31, 0.39, 0.6, man, radius=0.05)
    pen.rect(0.2, 0.55, 0.28, 0.88, man, radius=0.02)
    pen.rect(0.3, 0.55, 0.38, 0.88, man, radius=0.02)
    pen.rect(0.485, 0.1, 0.515, 0.9, _INK)  # divider
    pen.disc(0.71, 0.2, 0.075, woman)
    pen.poly([(0.71, 0.3), (0.87, 0.7), (0.55, 0.7)], woman)
    pen.rect(0.64, 0.66, 0.69, 0.88, woman)
    pen.rect(0.73, 0.66, 0.78, 0.88, woman)


@_icon("public_info", "no smoking", "red", "circle",
       "red crossed-out circle over a cigarette")
def _info_no_smoking(pen: _Pen, fill: RGB) -> None:
    _prohibition(pen, _WHITE)
    pen.rect(0.2, 0.5, 0.66, 0.6, _INK)
    pen.rect(0.67, 0.5, 0.79, 0.6, (245, 130, 20))  # glowing tip
    pen.line([(0.72, 0.42), (0.68, 0.34), (0.73, 0.26)], 0.035, (120, 120, 120))  # smoke
    _slash(pen)


@_icon("public_info", "wifi", "black", "fan", "black fan of curved bars above a dot")
def _info_wifi(pen: _Pen, fill: RGB) -> None:
    cx, cy = 0.5, 0.8
    pen.disc(cx, cy - 0.02, 0.075, _INK)
    for r in (0.22, 0.4, 0.58):
        pen.arc(cx, cy, r, 222, 318, 0.1, _INK)


@_icon("public_info", "parking", "blue", "square", "blue square with a white letter P")
def _info_parking(pen: _Pen, fill: RGB) -> None:
    pen.rect(0.1, 0.1, 0.9, 0.9, _SIGN_BLUE, radius=0.08)
    # Letter P built from shapes (no fonts): bowl = white rounded block with a blue hole.
    pen.rect(0.32, 0.2, 0.72, 0.6, _WHITE, radius=0.19)
    pen.rect(0.32, 0.2, 0.5, 0.6, _WHITE)
    pen.rect(0.46, 0.32, 0.6, 0.48, _SIGN_BLUE, radius=0.07)
    pen.rect(0.32, 0.2, 0.46, 0.82, _WHITE)


@_icon("public_info", "information", "blue", "circle", "blue disc with a white letter i")
def _info_information(pen: _Pen, fill: RGB) -> None:
    pen.disc(0.5, 0.5, 0.43, _SIGN_BLUE)
    pen.disc(0.5, 0.27, 0.075, _WHITE)
    pen.rect(0.43, 0.41, 0.57, 0.79, _WHITE, radius=0.02)


@_icon("public_info", "first aid", "red", "square", "red square with a white plus sign")
def _info_first_aid(pen: _Pen, fill: RGB) -> None:
    pen.rect(0.1, 0.1, 0.9, 0.9, _RED, radius=0.06)
    pen.rect(0.4, 0.2, 0.6, 0.8, _WHITE)
    pen.rect(0.2, 0.4, 0.8, 0.6, _WHITE)


@_icon("public_info", "elevator", "grey", "rectangle",
       "dark grey panel with an upward and a downward white triangle")
def _info_elevator(pen: _Pen, fill: RGB) -> None:
    pen.rect(0.18, 0.06, 0.82, 0.94, (80, 80, 85), radius=0.05)
    pen.poly([(0.5, 0.15), (0.73, 0.43), (0.27, 0.43)], _WHITE)
    pen.poly([(0.27, 0.57), (0.73, 0.57), (0.5, 0.85)], _WHITE)


@_icon("public_info", "exit", "green", "rectangle",
       "green panel with a white running figure and a doorway")
def _info_exit(pen: _Pen, fill: RGB) -> None:
    pen.rect(0.06, 0.16, 0.94, 0.84, _SIGN_GREEN, radius=0.04)
    pen.rect(0.62, 0.24, 0.86, 0.78, _WHITE)
    pen.rect(0.66, 0.28, 0.82, 0.78, _SIGN_GREEN)  # open doorway
    pen.disc(0.4, 0.3, 0.06, _WHITE)
    pen.line([(0.38, 0.39), (0.33, 0.56)], 0.07, _WHITE)  # torso
    pen.line([(0.33, 0.56), (0.2, 0.7)], 0.06, _WHITE)
    pen.line([(0.33, 0.56), (0.45, 0.64), (0.44, 0.77)], 0.06, _WHITE)
    pen.line([(0.22, 0.45), (0.37, 0.42), (0.5, 0.5)], 0.05, _WHITE)


@_icon("public_info", "recycling", "green", "triangle",
       "three green arrows chasing each other round a triangle")
def _info_recycling(pen: _Pen, fill: RGB) -> None:
    verts = [(0.5, 0.12), (0.9, 0.82), (0.1, 0.82)]
    for i in range(3):
        (x0, y0), (x1, y1) = verts[i], verts[(i + 1) % 3]
        dx, dy = x1 - x0, y1 - y0
        n = math.hypot(dx, dy)
        ux, uy = dx / n, dy / n
        a = (x0 + dx * 0.12, y0 + dy * 0.12)
        b = (x0 + dx * 0.64, y0 + dy * 0.64)
        pen.poly(_bar(a, b, 0.1), _SIGN_GREEN)
        tip = (x0 + dx * 0.88, y0 + dy * 0.88)
        pen.poly([tip, (b[0] - uy * 0.11, b[1] + ux * 0.11),
                  (b[0] + uy * 0.11, b[1] - ux * 0.11)], _SIGN_GREEN)


@_icon("public_info", "wheelchair access", "blue", "figure",
       "blue seated figure on a large wheel")
def _info_wheelchair(pen: _Pen, fill: RGB) -> None:
    c = _SIGN_BLUE
    pen.disc(0.47, 0.15, 0.075, c)
    pen.line([(0.45, 0.28), (0.45, 0.56), (0.68, 0.56), (0.78, 0.84)], 0.09, c)
    pen.line([(0.45, 0.38), (0.64, 0.38)], 0.07, c)  # arm
    pen.arc(0.42, 0.66, 0.22, 110, 400, 0.07, c)  # open wheel


# ---- weather ------------------------------------------------------------------------

_CLOUD_GREY: RGB = (150, 156, 168)
_DARK_CLOUD: RGB = (70, 74, 88)
_RAIN_BLUE: RGB = (25, 110, 230)
_SUN: RGB = (250, 190, 0)


@_icon("weather", "sunny", "yellow", "circle", "yellow disc with rays")
def _weather_sunny(pen: _Pen, fill: RGB) -> None:
    _sun(pen, 0.5, 0.5, 0.2, _SUN)


@_icon("weather", "cloudy", "grey", "cloud", "big grey cloud")
def _weather_cloudy(pen: _Pen, fill: RGB) -> None:
    _cloud(pen, 0.5, 0.5, 1.12, _CLOUD_GREY)


@_icon("weather", "partly cloudy", "yellow", "cloud", "yellow sun half hidden behind a grey cloud")
def _weather_partly(pen: _Pen, fill: RGB) -> None:
    _sun(pen, 0.62, 0.34, 0.15, _SUN)
    _cloud(pen, 0.43, 0.62, 0.9, _CLOUD_GREY)


@_icon("weather", "rainy", "grey", "cloud", "grey cloud with blue falling drops")
def _weather_rainy(pen: _Pen, fill: RGB) -> None:
    _cloud(pen, 0.5, 0.3, 0.95, _CLOUD_GREY)
    for x in (0.3, 0.5, 0.7):
        pen.line([(x + 0.04, 0.6), (x - 0.04, 0.86)], 0.075, _RAIN_BLUE)


@_icon("weather", "thunderstorm", "grey", "cloud", "dark cloud with a yellow zigzag bolt")
def _weather_storm(pen: _Pen, fill: RGB) -> None:
    _cloud(pen, 0.5, 0.3, 0.95, _DARK_CLOUD)
    pen.poly([(0.55, 0.46), (0.33, 0.72), (0.47, 0.72), (0.39, 0.95), (0.68, 0.62),
              (0.53, 0.62), (0.63, 0.46)], _SUN)


@_icon("weather", "snowy", "light blue", "snowflake", "light blue six-armed flake")
def _weather_snowy(pen: _Pen, fill: RGB) -> None:
    c, w = (70, 160, 230), 0.07
    for k in range(3):
        a = math.pi / 2 + k * math.pi / 3
        dx, dy = 0.4 * math.cos(a), 0.4 * math.sin(a)
        pen.line([(0.5 - dx, 0.5 - dy), (0.5 + dx, 0.5 + dy)], w, c)
        for sgn in (1, -1):  # small V branches on both ends of the spoke
            bx, by = 0.5 + sgn * 0.6 * dx, 0.5 + sgn * 0.6 * dy
            for da in (0.7, -0.7):
                b = a + (0 if sgn > 0 else math.pi) + da
                pen.line([(bx, by), (bx + 0.14 * math.cos(b), by + 0.14 * math.sin(b))], w, c)


@_icon("weather", "windy", "teal", "streaks", "three teal streaks curling at their ends")
def _weather_windy(pen: _Pen, fill: RGB) -> None:
    c, w = (20, 140, 150), 0.07
    for y, x1, r in ((0.3, 0.62, 0.09), (0.52, 0.72, 0.1), (0.74, 0.55, 0.08)):
        pen.line([(0.1, y), (x1, y)], w, c)
        pen.arc(x1, y - r, r, 180, 450, w, c)  # curl up and back over the streak


@_icon("weather", "foggy", "grey", "bars", "stack of grey horizontal bars")
def _weather_foggy(pen: _Pen, fill: RGB) -> None:
    c = (140, 140, 140)
    for i, (x0, x1) in enumerate(((0.12, 0.78), (0.22, 0.88), (0.1, 0.82), (0.2, 0.9))):
        y = 0.22 + 0.19 * i
        pen.rect(x0, y - 0.055, x1, y + 0.055, c, radius=0.05)


@_icon("weather", "clear night", "yellow", "crescent", "yellow crescent moon with small stars")
def _weather_night(pen: _Pen, fill: RGB) -> None:
    moon = (235, 185, 30)
    pen.disc(0.44, 0.52, 0.36, moon)
    pen.disc(0.62, 0.4, 0.3, _FACE)
    # Stars sit inside the bite so they never merge with the moon's horns.
    pen.poly(_star(0.72, 0.44, 0.11, 0.045), moon)
    pen.poly(_star(0.84, 0.2, 0.08, 0.033), moon)


VOCABULARY: dict[str, tuple[Concept, ...]] = {
    t: tuple(c for c, _ in entries) for t, entries in _REGISTRY.items()
}
_DRAWERS: dict[tuple[str, str], _Drawer] = {
    (c.task, c.name): fn for entries in _REGISTRY.values() for c, fn in entries
}


# --------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------


def concepts(task: str) -> tuple[Concept, ...]:
    """All concepts of ``task``, in a fixed order.

    Raises:
        ValueError: if ``task`` is not one of :data:`TASKS`.
    """
    try:
        return VOCABULARY[task]
    except KeyError:
        raise ValueError(f"unknown task {task!r}; expected one of: {', '.join(TASKS)}") from None


def get_concept(task: str, name: str) -> Concept:
    """The concept called ``name`` in ``task``.

    Raises:
        ValueError: on an unknown task or name (the message lists the valid names).
    """
    for c in concepts(task):
        if c.name == name:
            return c
    names = ", ".join(c.name for c in concepts(task))
    raise ValueError(f"unknown concept {name!r} for task {task!r}; expected one of: {names}")


def _canvas_size(size: int) -> int:
    # Supersample small icons (>= 512 px canvas) so LANCZOS can anti-alias them; cap the
    # canvas for large outputs to keep memory bounded.
    return max(size, _MIN_CANVAS, min(4 * size, _MAX_SUPERSAMPLE_CANVAS))


def draw_concept(concept: Concept, size: int = 256, colour: str | None = None) -> Image.Image:
    """Render ``concept`` as the RGB ``size`` x ``size`` top face of a board.

    Args:
        concept: a concept from :data:`VOCABULARY`.
        size: output side in pixels.
        colour: a :data:`COLOURS` name used to fill concepts whose colour is per-episode
            (``concept.colour == ''``, i.e. the shape task; defaults to
            :data:`DEFAULT_SHAPE_COLOUR`).  Concepts with an intrinsic colour ignore it.

    Raises:
        ValueError: on an unknown concept or colour name, or a non-positive size.
    """
    if size < 1:
        raise ValueError(f"size must be >= 1, got {size}")
    if colour is not None and colour not in COLOURS:
        raise ValueError(f"unknown colour {colour!r}; expected one of: {', '.join(COLOURS)}")
    drawer = _DRAWERS.get((concept.task, concept.name))
    if drawer is None:
        raise ValueError(f"{concept!r} is not in VOCABULARY")
    fill = COLOURS[colour or DEFAULT_SHAPE_COLOUR]

    hi = _canvas_size(size)
    img = Image.new("RGB", (hi, hi), _FACE)
    pen = _Pen(img)
    drawer(pen, fill)
    # Frame drawn last so it also trims anything (e.g. crescent bites) painted near the edge.
    if concept.task == "color":
        pen.draw.rectangle([0, 0, hi - 1, hi - 1], outline=(235, 235, 235), width=pen._w(0.04))
    else:
        pen.draw.rectangle([0, 0, hi - 1, hi - 1], outline=_FRAME, width=pen._w(0.025))
    if hi != size:
        img = img.resize((size, size), Image.Resampling.LANCZOS)
    return img


def contact_sheet(task: str, size: int = 32, colour_cycle: bool = True) -> Image.Image:
    """Grid of every concept of ``task`` drawn at ``size`` px, upscaled (nearest) for viewing.

    Each tile is labelled with the concept name (PIL's built-in font; labels are for humans
    only and never appear on board faces).  With ``colour_cycle`` the shape task cycles
    through the Color-task colours; otherwise every shape uses the default colour.
    """
    items = concepts(task)
    zoom = max(1, round(128 / size))
    tile = size * zoom
    label_h = 14
    cols = min(len(items), 5)
    rows = math.ceil(len(items) / cols)
    pad = 6
    sheet = Image.new("RGB", (cols * (tile + pad) + pad, rows * (tile + label_h + pad) + pad),
                      (60, 60, 60))  # mid-dark backdrop so light board edges stay visible
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default()
    for i, c in enumerate(items):
        colour = _COLOUR_TASK_COLOURS[i % len(_COLOUR_TASK_COLOURS)] if colour_cycle else None
        icon = draw_concept(c, size, colour=colour if not c.colour else None)
        x = pad + (i % cols) * (tile + pad)
        y = pad + (i // cols) * (tile + label_h + pad)
        sheet.paste(icon.resize((tile, tile), Image.Resampling.NEAREST), (x, y))
        draw.text((x, y + tile + 1), c.name[:22], fill=(235, 235, 235), font=font)
    return sheet
