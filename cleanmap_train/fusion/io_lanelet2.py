"""Lanelet2 OSM reader: lane-marking ways as metric lane lines (SPEC section 8, map input).

Lanelet2 maps are OSM XML: nodes carry ``lat``/``lon`` (optionally an ``ele`` tag), ways list node
references and carry ``type``/``subtype`` tags. Lane markings are ways of ``type=line_thin`` or
``line_thick`` (``subtype=solid``/``dashed``...); road edges are ``road_border`` / ``curbstone``.

Projection: a local tangent plane (east-north-up) at an origin, computed exactly through
Earth-centred coordinates on the WGS84 ellipsoid; no pyproj needed. Over a few kilometres the
ENU plane departs from a conformal projection by millimetres, far below lane-detection error.

Lanelet2 splits one painted line into many short ways (one per lanelet; median 11.7 m in the
Karlsruhe example). With ``merge_chains`` ways of the same type that meet end to end at a node
where no third way of the selected types ends, and that continue within ``max_turn_deg``, are
joined into one lane line.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .maps import LaneLine, MapError

LANE_MARKING_TYPES = ("line_thin", "line_thick")
ROAD_EDGE_TYPES = ("road_border", "curbstone")

_WGS84_A = 6378137.0
_WGS84_F = 1 / 298.257223563
_WGS84_E2 = _WGS84_F * (2 - _WGS84_F)


@dataclass(frozen=True)
class LocalTangentPlane:
    """East-north-up frame at ``(lat0, lon0, h0)`` (degrees, metres) on the WGS84 ellipsoid."""

    lat0: float
    lon0: float
    h0: float = 0.0

    @staticmethod
    def _ecef(lat, lon, h):
        lat, lon = np.radians(lat), np.radians(lon)
        n = _WGS84_A / np.sqrt(1 - _WGS84_E2 * np.sin(lat) ** 2)
        return np.stack([(n + h) * np.cos(lat) * np.cos(lon), (n + h) * np.cos(lat) * np.sin(lon),
                         (n * (1 - _WGS84_E2) + h) * np.sin(lat)], axis=-1)

    def to_enu(self, lat, lon, h=0.0) -> np.ndarray:
        """``(..., 3)`` east, north, up in metres of points given in degrees / metres."""
        lat, lon = np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)
        h = np.broadcast_to(np.asarray(h, dtype=np.float64), lat.shape)
        d = self._ecef(lat, lon, h) - self._ecef(self.lat0, self.lon0, self.h0)
        la, lo = np.radians(self.lat0), np.radians(self.lon0)
        rot = np.array([[-np.sin(lo), np.cos(lo), 0.0],
                        [-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)],
                        [np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)]])
        return d @ rot.T


@dataclass
class Lanelet2Map:
    """Lane lines read from a Lanelet2 file, in the ENU frame ``projection``."""

    path: Path
    lanes: list[LaneLine]
    projection: LocalTangentPlane
    n_ways: int
    way_types: dict[str, int] = field(default_factory=dict)


def _parse(path: Path):
    if not path.is_file():
        raise MapError(f"{path}: no such Lanelet2 map file")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise MapError(f"{path}: not valid OSM XML ({e})") from None
    if root.tag != "osm":
        raise MapError(f"{path}: root element is <{root.tag}>, expected <osm>")
    nodes: dict[str, tuple[float, float, float | None]] = {}
    for n in root.iter("node"):
        nid = n.get("id")
        try:
            lat, lon = float(n.get("lat")), float(n.get("lon"))
        except (TypeError, ValueError):
            raise MapError(f"{path}: node {nid} has no valid lat/lon "
                           f"(lat={n.get('lat')!r}, lon={n.get('lon')!r})") from None
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise MapError(f"{path}: node {nid} has lat/lon out of range: {lat}, {lon}")
        ele = None
        for tag in n.iter("tag"):
            if tag.get("k") == "ele":
                try:
                    ele = float(tag.get("v"))
                except (TypeError, ValueError):
                    raise MapError(f"{path}: node {nid} has a non-numeric ele tag {tag.get('v')!r}") from None
        nodes[nid] = (lat, lon, ele)
    ways = []
    for w in root.iter("way"):
        tags = {t.get("k"): t.get("v") for t in w.iter("tag")}
        ways.append((w.get("id"), [nd.get("ref") for nd in w.iter("nd")], tags))
    return nodes, ways


def _turn_ok(a: np.ndarray, b: np.ndarray, max_turn_deg: float) -> bool:
    """True when chain ``a`` (ending where ``b`` starts) continues into ``b`` within the turn limit."""
    da, db = a[-1] - a[-2], b[1] - b[0]
    na, nb = np.linalg.norm(da), np.linalg.norm(db)
    if na == 0 or nb == 0:
        return True
    return float(np.dot(da, db) / (na * nb)) >= np.cos(np.radians(max_turn_deg))


def _merge_chains(items, xy, max_turn_deg: float):
    """Join ``(id, refs, type, subtype)`` ways end to end.

    Two ways are joined at a node when exactly two selected ways end there, both have the same
    type, and the heading changes by at most ``max_turn_deg`` (``xy(refs)`` gives coordinates).
    Returns ``(way ids, node refs, type, subtypes)`` per chain.
    """
    ends = defaultdict(list)
    for i, (_, refs, _, _) in enumerate(items):
        ends[refs[0]].append(i)
        ends[refs[-1]].append(i)
    used = [False] * len(items)
    chains = []
    for i in range(len(items)):
        if used[i]:
            continue
        used[i] = True
        wid, refs, typ, sub = items[i]
        chain_ids, chain_refs, subs = [wid], list(refs), [sub]
        for forward in (True, False):
            while True:
                node = chain_refs[-1] if forward else chain_refs[0]
                cands = [k for k in ends[node] if not used[k]]
                if len(ends[node]) != 2 or len(cands) != 1 or items[cands[0]][2] != typ:
                    break
                j = cands[0]
                nrefs = list(items[j][1])
                if forward:
                    if nrefs[0] != node:
                        nrefs.reverse()
                    if not _turn_ok(xy(chain_refs[-2:]), xy(nrefs[:2]), max_turn_deg):
                        break
                    chain_refs = chain_refs + nrefs[1:]
                    chain_ids.append(items[j][0])
                else:
                    if nrefs[-1] != node:
                        nrefs.reverse()
                    if not _turn_ok(xy(nrefs[-2:]), xy(chain_refs[:2]), max_turn_deg):
                        break
                    chain_refs = nrefs[:-1] + chain_refs
                    chain_ids.insert(0, items[j][0])
                subs.append(items[j][3])
                used[j] = True
        chains.append((chain_ids, chain_refs, typ, subs))
    return chains


def read_lanelet2(path, *, line_types: tuple[str, ...] = LANE_MARKING_TYPES,
                  origin: tuple[float, float] | None = None, merge_chains: bool = True,
                  max_turn_deg: float = 30.0) -> Lanelet2Map:
    """Read the ways of ``line_types`` from a Lanelet2 OSM file as lane lines in metres.

    Args:
        path: the ``.osm`` file.
        line_types: way ``type`` tags to read (default: the lane markings ``line_thin``/``line_thick``;
            add :data:`ROAD_EDGE_TYPES` for road borders and curbstones).
        origin: ``(lat, lon)`` of the local frame's origin; default the mean of all nodes.
        merge_chains: join ways that continue each other (see the module docstring).
        max_turn_deg: largest heading change at a joint for ``merge_chains``.

    Raises:
        MapError: missing or malformed file, a way that references a missing node, no such ways.
    """
    path = Path(path)
    nodes, ways = _parse(path)
    if not nodes:
        raise MapError(f"{path}: the file has no nodes")
    if origin is None:
        ll = np.array([(v[0], v[1]) for v in nodes.values()])
        origin = (float(ll[:, 0].mean()), float(ll[:, 1].mean()))
    proj = LocalTangentPlane(float(origin[0]), float(origin[1]))
    counts: dict[str, int] = defaultdict(int)
    items = []
    for wid, refs, tags in ways:
        typ = tags.get("type", "")
        counts[typ] += 1
        if typ not in line_types:
            continue
        for r in refs:
            if r not in nodes:
                raise MapError(f"{path}: way {wid} references node {r}, which is not in the file")
        if len(refs) < 2:
            raise MapError(f"{path}: way {wid} (type {typ}) has {len(refs)} node(s); a line needs 2")
        items.append((wid, refs, typ, tags.get("subtype", "")))
    if not items:
        raise MapError(f"{path}: no ways of type {', '.join(line_types)} "
                       f"(types present: {', '.join(sorted(k for k in counts if k)) or 'none'})")
    ids = list(nodes)
    pos = {nid: i for i, nid in enumerate(ids)}
    arr = np.array([nodes[i][:2] for i in ids])
    ele = np.array([np.nan if nodes[i][2] is None else nodes[i][2] for i in ids])
    enu = proj.to_enu(arr[:, 0], arr[:, 1], np.nan_to_num(ele))
    if merge_chains:
        groups = _merge_chains(items, lambda refs: enu[[pos[r] for r in refs], :2], max_turn_deg)
    else:
        groups = [([wid], refs, typ, [sub]) for wid, refs, typ, sub in items]
    lanes = []
    for chain_ids, refs, typ, subs in groups:
        rows = np.array([pos[r] for r in refs])
        pts = enu[rows, :2]
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6])
        rows, pts = rows[keep], pts[keep]
        if len(pts) < 2:
            continue
        z = ele[rows] if np.isfinite(ele[rows]).all() else None
        subtype = "|".join(dict.fromkeys(s for s in subs if s))
        lid = chain_ids[0] if len(chain_ids) == 1 else "+".join(chain_ids)
        lanes.append(LaneLine(id=f"way:{lid}", points=pts, type=typ, subtype=subtype, z=z))
    return Lanelet2Map(path=path, lanes=lanes, projection=proj, n_ways=len(ways), way_types=dict(counts))
