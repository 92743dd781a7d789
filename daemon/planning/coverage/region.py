"""The field as the coverage planner sees it: mowable area, buffers, where the machine fits.

From a :class:`~daemon.planning.fields.Field` and the machine (:class:`Machine`):

- every obstacle's **keep-out buffer**: its area grown by ``margin_m`` (the deck's edge may
  come this close, no closer); a tree row's buffer is the convex hull of its trees' buffers
  (lanes pass a row straight: the notches between its trees are not reachable);
- **narrow gaps**: places narrower than the deck between buffers, or between a buffer and
  the boundary (the morphological closing by half the deck width) — not mowable, reported;
- the **mowable area** ``mowable`` = field minus buffers minus narrow gaps;
- the **drivable region** ``drivable``: where the machine's centre may be so that its
  footprint (a disc of radius ``reach`` = max(half track width, half deck width)) stays in
  the field and out of every buffer; every planned point is checked against it;
- the obstacles sorted by how lanes treat them (:class:`Zone`): **ringed** keep-outs larger
  than the deck get headland rings, **blocks** of parallel tree rows get a headland around
  them and are mown along their alleys, **walls** (other obstacles longer than a U-turn)
  split the cells, **small** ones (trees, poles) are passed by lanes with a detour.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from daemon.planning.coverage.cells import long_axis
from daemon.planning.fields import Field

CHECK_TOLERANCE_M = 0.005  # points this close outside the drivable region still count inside
ALLEY_PARALLEL_DEG = 20.0  # rows within this of each other's direction form one block
ROW_ASPECT = 2.0  # trees whose group is this much longer than wide are a row
CLEAR_M = 0.25  # pieces of a pass end this far inside the drivable region (room to link)


@dataclass(frozen=True)
class Machine:
    width_m: float  # deck (cutting) width
    overlap_m: float  # between neighbouring passes
    half_width_m: float  # half the track width: 0.5 * (gauge + track width)
    radius_m: float  # smallest turning radius
    margin_m: float  # keep-out buffer: the deck's edge stays this far from obstacles

    @property
    def spacing_m(self) -> float:
        return self.width_m - self.overlap_m

    @property
    def reach_m(self) -> float:
        """Radius of the footprint disc: what must stay inside the field and out of buffers."""
        return max(self.half_width_m, 0.5 * self.width_m)


@dataclass(frozen=True)
class Zone:
    kind: str  # "ringed" | "row" | "wall" | "small" (before classifying: keep-out, tree, row)
    area: BaseGeometry  # the keep-out buffer (Polygon)
    where: str
    direction: float = 0.0  # rows: the row's direction, rad (mod pi)


@dataclass(frozen=True)
class Block:
    """Parallel tree rows close together: lanes run along the alleys between them."""

    hull: BaseGeometry
    rows: tuple[Zone, ...]
    direction: float  # rad, mod pi


def _diameter(g: BaseGeometry) -> float:
    return 2.0 * float(shapely.minimum_bounding_radius(g))


def _aspect(rect: shapely.Polygon) -> float:
    c = np.asarray(rect.exterior.coords)
    a, b = np.hypot(*(c[1] - c[0])), np.hypot(*(c[2] - c[1]))
    return float(max(a, b) / max(min(a, b), 1e-9))


def _strip(line: BaseGeometry, half: float) -> BaseGeometry:
    """A tree row's strip: the line, extended by ``half`` at both ends, buffered flat."""
    c = np.asarray(line.coords)
    d0, d1 = c[1] - c[0], c[-1] - c[-2]
    c[0] = c[0] - half * d0 / max(float(np.hypot(*d0)), 1e-9)
    c[-1] = c[-1] + half * d1 / max(float(np.hypot(*d1)), 1e-9)
    return shapely.LineString(c).buffer(half, cap_style="flat", join_style="round")


class FieldModel:
    """Buffers, mowable and drivable regions and obstacle classes of one field for a machine."""

    def __init__(self, field: Field, machine: Machine):
        self.field = field
        self.machine = machine
        b = field.boundary
        self.boundary = b
        m = machine
        zones: list[Zone] = []
        tree_discs: list[BaseGeometry] = []
        for o in field.obstacles:
            area = o.area.buffer(m.margin_m) if m.margin_m > 0 else o.area
            if o.kind == "tree":
                tree_discs.append(area)
            elif o.kind == "tree-row":
                strip = _strip(o.geometry, o.radius_m + m.margin_m)
                zones.append(Zone("row", strip, o.where, long_axis(strip)))
            else:
                zones.append(Zone("keep-out", area, o.where))
        zones += self._tree_groups(tree_discs)
        self.zones = tuple(self._classify(z) for z in zones)
        buffers = shapely.union_all([z.area for z in self.zones]) if self.zones else None
        self.buffers = shapely.Polygon() if buffers is None else buffers.intersection(b)
        outside = shapely.box(*b.buffer(10.0).bounds).difference(b)
        solid = outside if buffers is None else shapely.union_all([outside, buffers])
        h = 0.5 * m.width_m
        closed = solid.buffer(h, quad_segs=16).buffer(-h, quad_segs=16)
        self.gaps = closed.difference(solid).intersection(b)
        self.mowable = b.difference(shapely.union_all([self.buffers, self.gaps]))
        drivable: BaseGeometry = b.buffer(-m.reach_m, quad_segs=16)
        if buffers is not None:
            drivable = drivable.difference(buffers.buffer(m.reach_m, quad_segs=16))
        self.drivable = drivable
        self.drivable_tolerant = drivable.buffer(CHECK_TOLERANCE_M)
        shapely.prepare(self.drivable_tolerant)
        self.clear = drivable.buffer(-CLEAR_M)
        shapely.prepare(self.clear)
        self.blocks = self._blocks()
        rings_around = self.zones_of("ringed") + [b.hull for b in self.blocks]
        # what headland rings go around: the boundary, keep-outs larger than the deck and
        # blocks of tree rows (whose alleys are mown along the rows, turning in that headland)
        self.ring_base = b.difference(shapely.union_all(rings_around)) if rings_around else b

    # ------------------------------------------------------------------ classes

    def _tree_groups(self, discs: list[BaseGeometry]) -> list[Zone]:
        """Trees whose buffers are closer than the deck width form a row (its convex hull)."""
        if not discs:
            return []
        h = 0.5 * self.machine.width_m
        merged = shapely.union_all(discs).buffer(h).buffer(-h)
        parts = list(getattr(merged, "geoms", [merged]))
        tree = shapely.STRtree(discs)
        zones = []
        for part in parts:
            members = tree.query(part, predicate="intersects")
            if len(members) >= 2:
                hull = shapely.convex_hull(shapely.union_all([discs[i] for i in members]))
                rect = shapely.minimum_rotated_rectangle(hull)
                if isinstance(rect, shapely.Polygon) and _aspect(rect) >= ROW_ASPECT:
                    hull = rect  # a row: its strip, ends squared like a row of lines
                zones.append(Zone("row", hull, f"tree row of {len(members)} trees",
                                  long_axis(hull)))
            else:
                zones.append(Zone("tree", part, "tree"))
        return zones

    def _classify(self, z: Zone) -> Zone:
        m = self.machine
        d = _diameter(z.area)
        if z.kind == "keep-out" and d > m.width_m:
            return Zone("ringed", z.area, z.where)
        if d <= 2.0 * m.radius_m:
            return Zone("small", z.area, z.where, z.direction)
        if z.kind == "row":
            return z
        return Zone("wall", z.area, z.where)

    def _blocks(self) -> tuple[Block, ...]:
        rows = [z for z in self.zones if z.kind == "row"]
        m = self.machine
        reach = max(4.0 * m.radius_m, 5.0 * m.width_m)
        parent = list(range(len(rows)))

        def find(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for i in range(len(rows)):
            for j in range(i + 1, len(rows)):
                dd = abs(rows[i].direction - rows[j].direction) % math.pi
                if min(dd, math.pi - dd) <= math.radians(ALLEY_PARALLEL_DEG) and \
                        rows[i].area.distance(rows[j].area) <= reach:
                    parent[find(i)] = find(j)
        groups: dict[int, list[Zone]] = {}
        for i, z in enumerate(rows):
            groups.setdefault(find(i), []).append(z)
        blocks = []
        for members in groups.values():
            if len(members) < 2:
                continue
            # mean direction of axial data: average the doubled angles
            c = sum(math.cos(2 * z.direction) for z in members)
            s = sum(math.sin(2 * z.direction) for z in members)
            hull = shapely.convex_hull(shapely.union_all([z.area for z in members]))
            blocks.append(Block(hull.intersection(self.boundary), tuple(members),
                                (0.5 * math.atan2(s, c)) % math.pi))
        return tuple(blocks)

    def zones_of(self, *kinds: str) -> list[BaseGeometry]:
        return [z.area for z in self.zones if z.kind in kinds]

    # ------------------------------------------------------------------ checks

    def inside(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Per point: the machine's footprint there stays in the field and out of buffers."""
        return np.asarray(shapely.contains_xy(self.drivable_tolerant, x, y))

    def clear_of(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Per point: inside the drivable region by a margin (CLEAR_M)."""
        return np.asarray(shapely.contains_xy(self.clear, x, y))

    def all_inside(self, x: np.ndarray, y: np.ndarray) -> bool:
        """The polyline through the points (segments too, not only the points) stays in."""
        if len(x) < 2 or not self.inside(x, y).all():
            return bool(len(x) >= 1 and self.inside(x, y).all())
        line = shapely.LineString(np.column_stack((x, y)))
        return bool(self.drivable_tolerant.contains(line))
