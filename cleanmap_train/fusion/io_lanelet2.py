"""Lanelet2 maps in: lane markings and road borders as metric lane lines, read with ``lanelet2``.

CleanMAP updates an HD map (the prior) from crowdsourced local maps; here the prior is a Lanelet2
OSM file. The official ``lanelet2`` package loads it (``lanelet2.io.loadRobust``) with the
projector of a :class:`~.geo.GeoFrame` whose origin is given or taken from the map (the
``<geoReference>`` header's ``lat_0``/``lon_0`` when there is one, else the mean of the nodes).
Lane lines are the line strings whose ``type`` is one of ``line_types`` (default the lane markings
``line_thin``/``line_thick``; :data:`ROAD_EDGE_TYPES` adds ``road_border``/``curbstone``), with
their ids, ``type`` and ``subtype``; ways that continue each other are joined (:mod:`.chains`).

What this module does that the library does not: before loading, one pass over the XML checks
what ``lanelet2`` accepts silently or reports only as text (a node without a valid latitude, a
non-finite or absurd coordinate in any axis: ``lat``/``lon``, ``ele``, ``local_x``/``local_y``,
``x``/``y``; a node, way or relation id defined twice; a way of a selected type that references a
missing node or has one node) and raises
:class:`MapError` naming the file and the element; it finds the map-derived origin; and it records
which nodes carry an ``ele`` tag (the library reads a missing elevation as 0). A file larger than
:data:`MAX_MAP_BYTES` is refused before it is parsed, naming its size (its memory is about 50
times its size).

Two kinds of element the library does not load as written. A **broken** one (any other way that
references a node not in the file, a relation with a member that is missing or broken) is dropped
or emptied by ``lanelet2`` (a lanelet keeps a bound with no points): it is listed in
``Lanelet2Map.dropped`` (``cleanmap fusion run`` prints each and writes them in its report) and
left out of the updated map, never copied into it as if valid. An element of a type the library
does not implement (regulatory elements such as Autoware's ``detection_area``) does not stop the
reading: it is listed in ``Lanelet2Map.load_errors`` and put back by the writer
(:mod:`.lanelet2_update`).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .chains import merge_chains as join_ways
from .geo import GeoFrame
from .maps import LaneLine, MapError

LANE_MARKING_TYPES = ("line_thin", "line_thick")
ROAD_EDGE_TYPES = ("road_border", "curbstone")
#: Elevations outside this range (metres) are errors: the Dead Sea shore is at -430 m, the
#: Challenger Deep at -10,935 m, Everest at 8,849 m.
ELEVATION_RANGE = (-11000.0, 9000.0)
#: Planar coordinate tags some tools keep beside lat/lon, and the largest magnitude they may have (m).
PLANAR_TAGS = ("local_x", "local_y", "x", "y")
PLANAR_MAX = 1e8
#: The largest Lanelet2 file read: the XML tree and the library's map take about 50 times the
#: file's size (a 79 MB map of 10^6 nodes peaked at 3.95 GB), so 64 MiB stays near 3 GB. A larger
#: map is refused with its size named; split it into regions (``osmium extract``) and fuse each.
MAX_MAP_BYTES = 64 * 2**20
_GEOREF = re.compile(r"\+lat_0=(?P<lat>[-+0-9.eE]+).*?\+lon_0=(?P<lon>[-+0-9.eE]+)")


@dataclass
class OsmScan:
    """What the pre-pass over the XML found (see the module docstring)."""

    latlon: dict[int, tuple[float, float]]
    with_ele: set[int]
    way_types: dict[int, str]
    georef_origin: tuple[float, float] | None
    max_id: int
    #: (kind, id) -> why the element is broken (see the module docstring)
    broken: dict[tuple[str, int], str] = field(default_factory=dict)


@dataclass
class Lanelet2Map:
    """Lane lines of a Lanelet2 file in the metres of ``frame``, and the loaded map itself.

    ``ways[lane id]`` lists the Lanelet2 line-string ids a lane line was joined from, in order;
    ``lanelet_map`` is the ``lanelet2.core.LaneletMap``; ``load_errors`` what the library skipped.
    """

    path: Path
    lanes: list[LaneLine]
    frame: GeoFrame
    n_ways: int
    way_types: dict[str, int]
    lanelet_map: object = field(repr=False, default=None)
    ways: dict[str, list[int]] = field(default_factory=dict)
    load_errors: list[str] = field(default_factory=list)
    scan: OsmScan | None = field(default=None, repr=False)

    @property
    def dropped(self) -> list[str]:
        """One line per broken element of the file: what is wrong and that it is left out."""
        return [f"{self.path}: {why}; lanelet2 drops or empties it, so it is left out of the updated map"
                for why in (self.scan.broken.values() if self.scan else ())]

    @property
    def dropped_ids(self) -> set[tuple[str, int]]:
        """``(kind, id)`` of every broken element (``("way", 102)``)."""
        return set(self.scan.broken) if self.scan else set()

    @property
    def name(self) -> str:
        """The file name and where the map lies (for reports)."""
        lat = np.array([v[0] for v in self.scan.latlon.values()]) if self.scan else np.array([self.frame.lat0])
        lon = np.array([v[1] for v in self.scan.latlon.values()]) if self.scan else np.array([self.frame.lon0])
        return (f"{self.path.name} (Lanelet2, lat {lat.min():.4f} to {lat.max():.4f}, "
                f"lon {lon.min():.4f} to {lon.max():.4f})")


def _id(text, path: Path, what: str) -> int:
    try:
        return int(text)
    except (TypeError, ValueError):
        raise MapError(f"{path}: {what} has a non-integer id {text!r}") from None


def _defined_once(seen: set[int], eid: int, path: Path, kind: str) -> None:
    """Record element ``eid`` of ``kind``; one defined twice is an error (``lanelet2`` keeps one of
    the definitions without a word: a node may then lie kilometres from where its ways lead)."""
    if eid in seen:
        raise MapError(f"{path}: {kind} {eid} is defined twice; an OSM id names one {kind}")
    seen.add(eid)


def scan_osm(path, line_types: tuple[str, ...] = (), max_bytes: int = MAX_MAP_BYTES) -> OsmScan:
    """Check the XML and collect what :func:`read_lanelet2` needs besides the library (see above);
    a file over ``max_bytes`` is a :class:`MapError` naming its size, read no further."""
    path = Path(path)
    if not path.is_file():
        raise MapError(f"{path}: no such Lanelet2 map file")
    size = path.stat().st_size
    if size > max_bytes:
        raise MapError(f"{path}: a Lanelet2 map of {size / 2**20:.1f} MiB is larger than the {max_bytes / 2**20:.0f} "
                       f"MiB read (reading it takes about 50 times its size, {50 * size / 2**30:.1f} GB); split it "
                       "into regions (e.g. osmium extract) and fuse each")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise MapError(f"{path}: not valid OSM XML ({e})") from None
    if root.tag != "osm":
        raise MapError(f"{path}: root element is <{root.tag}>, expected <osm>")
    latlon: dict[int, tuple[float, float]] = {}
    with_ele: set[int] = set()
    max_id = 0
    defined: dict[str, set[int]] = {"node": set(), "way": set(), "relation": set()}
    for n in root.iter("node"):
        nid = _id(n.get("id"), path, "a node")
        _defined_once(defined["node"], nid, path, "node")
        max_id = max(max_id, abs(nid))
        if n.get("action") == "delete":
            continue
        try:
            lat, lon = float(n.get("lat")), float(n.get("lon"))
        except (TypeError, ValueError):
            raise MapError(f"{path}: node {nid} has no valid lat/lon "
                           f"(lat={n.get('lat')!r}, lon={n.get('lon')!r})") from None
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise MapError(f"{path}: node {nid} has lat/lon out of range: {lat}, {lon}")
        latlon[nid] = (lat, lon)
        for tag in n.iter("tag"):
            k = tag.get("k")
            if k == "ele":
                try:
                    ele = float(tag.get("v"))
                except (TypeError, ValueError):
                    raise MapError(f"{path}: node {nid} has a non-numeric ele tag {tag.get('v')!r}") from None
                lo, hi = ELEVATION_RANGE
                if not lo <= ele <= hi:  # NaN fails too
                    raise MapError(f"{path}: node {nid} has ele={tag.get('v')!r}, not an elevation in "
                                   f"{lo:g}..{hi:g} m")
                with_ele.add(nid)
            elif k in PLANAR_TAGS:
                try:
                    v = float(tag.get("v"))
                except (TypeError, ValueError):
                    continue  # not a coordinate this package reads
                if not abs(v) <= PLANAR_MAX:
                    raise MapError(f"{path}: node {nid} has {k}={tag.get('v')!r}, not a coordinate "
                                   f"(finite, at most {PLANAR_MAX:g} m)")
    way_types: dict[int, str] = {}
    broken: dict[tuple[str, int], str] = {}
    for w in root.iter("way"):
        wid = _id(w.get("id"), path, "a way")
        _defined_once(defined["way"], wid, path, "way")
        max_id = max(max_id, abs(wid))
        if w.get("action") == "delete":
            continue
        typ = next((t.get("v") for t in w.iter("tag") if t.get("k") == "type"), "")
        way_types[wid] = typ
        refs = [nd.get("ref") for nd in w.iter("nd")]
        missing = [r for r in refs if _id(r, path, f"way {wid} node reference") not in latlon]
        if typ in line_types:
            if missing:
                raise MapError(f"{path}: way {wid} references node {missing[0]}, which is not in the file")
            if len(refs) < 2:
                raise MapError(f"{path}: way {wid} (type {typ}) has {len(refs)} node(s); a line needs 2")
        elif missing:
            broken[("way", wid)] = (f"way {wid} (type {typ or 'none'}) references node {missing[0]}, which is "
                                    "not in the file")
    relations = {}
    for r in root.iter("relation"):
        rid = _id(r.get("id"), path, "a relation")
        _defined_once(defined["relation"], rid, path, "relation")
        max_id = max(max_id, abs(rid))
        if r.get("action") != "delete":
            typ = next((t.get("v") for t in r.iter("tag") if t.get("k") == "type"), "")
            relations[rid] = (typ, [(m.get("type"), m.get("ref")) for m in r.iter("member")])
    present = {"node": set(latlon), "way": set(way_types), "relation": set(relations)}
    changed = True
    while changed:  # a relation built on a broken or missing element is broken too
        changed = False
        for rid, (typ, members) in relations.items():
            if ("relation", rid) in broken:
                continue
            for kind, ref in members:
                try:
                    key = (kind, int(ref))
                except (TypeError, ValueError):
                    continue
                if key in broken or (kind in present and key[1] not in present[kind]):
                    what = "broken" if key in broken else "not in the file"
                    broken[("relation", rid)] = (f"relation {rid} (type {typ or 'none'}) has member {kind} {ref}, "
                                                 f"which is {what}")
                    changed = True
                    break
    geo = root.find("geoReference")
    origin = None
    if geo is not None and geo.text and (m := _GEOREF.search(geo.text)):
        origin = (float(m.group("lat")), float(m.group("lon")))
    return OsmScan(latlon, with_ele, way_types, origin, max_id, broken)


def map_origin(scan: OsmScan) -> tuple[float, float]:
    """The map-derived origin: the ``<geoReference>`` origin, else the mean node position."""
    if scan.georef_origin is not None:
        return scan.georef_origin
    ll = np.array(list(scan.latlon.values()))
    return float(ll[:, 0].mean()), float(ll[:, 1].mean())


def load_lanelet_map(path, frame: GeoFrame):
    """``(lanelet2 LaneletMap, error messages)`` of ``path`` projected with ``frame``."""
    from lanelet2.io import loadRobust

    try:
        lmap, errors = loadRobust(str(path), frame.projector)
    except RuntimeError as e:
        raise MapError(f"{path}: lanelet2 could not load the map ({e})") from None
    return lmap, [e.strip() for e in errors if e.strip() and not e.startswith("Errors ocurred")]


def read_lanelet2(path, *, line_types: tuple[str, ...] = LANE_MARKING_TYPES,
                  origin: tuple[float, float] | None = None, projection: str = "utm",
                  merge: bool = True, max_turn_deg: float = 30.0, merge_chains: bool | None = None
                  ) -> Lanelet2Map:
    """Read the line strings of ``line_types`` from a Lanelet2 OSM file as lane lines in metres.

    Args:
        path: the ``.osm`` file.
        line_types: line-string ``type`` tags to read.
        origin: ``(lat, lon)`` of the metric frame; default the map-derived origin (see above).
        projection: ``utm`` or ``local_cartesian`` (:class:`~.geo.GeoFrame`).
        merge: join ways that continue each other (:mod:`.chains`); ``merge_chains`` is its old name.
        max_turn_deg: largest heading change at a joint.

    Raises:
        MapError: missing or malformed file or element, or no line string of ``line_types``.
    """
    if merge_chains is not None:
        merge = merge_chains
    path = Path(path)
    scan = scan_osm(path, line_types)
    if not scan.latlon:
        raise MapError(f"{path}: the file has no nodes")
    frame = GeoFrame(*(origin if origin is not None else map_origin(scan)), projection=projection)
    lmap, errors = load_lanelet_map(path, frame)
    counts: Counter[str] = Counter()
    items = []
    for ls in lmap.lineStringLayer:
        attrs = ls.attributes
        typ = attrs["type"] if "type" in attrs else ""
        counts[typ] += 1
        if typ in line_types:
            items.append((int(ls.id), [int(p.id) for p in ls], typ, attrs["subtype"] if "subtype" in attrs else ""))
    if not items:
        raise MapError(f"{path}: no line strings of type {', '.join(line_types)} "
                       f"(types present: {', '.join(sorted(k for k in counts if k)) or 'none'})")
    xyz = {int(p.id): (p.x, p.y, p.z) for p in lmap.pointLayer}

    def xy(refs):
        return np.array([xyz[r][:2] for r in refs])

    groups = join_ways(items, xy, max_turn_deg) if merge else [([w], r, t, [s]) for w, r, t, s in items]
    lanes, ways = [], {}
    for chain_ids, refs, typ, subs in groups:
        pts = np.array([xyz[r] for r in refs])
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1) > 1e-6])
        pts, kept = pts[keep], [r for r, k in zip(refs, keep, strict=True) if k]
        if len(pts) < 2:
            continue
        z = pts[:, 2] if all(r in scan.with_ele for r in kept) else None
        subtype = "|".join(dict.fromkeys(s for s in subs if s))
        lid = "way:" + "+".join(str(w) for w in chain_ids)
        lanes.append(LaneLine(id=lid, points=pts[:, :2], type=typ, subtype=subtype, z=z))
        ways[lid] = list(chain_ids)
    return Lanelet2Map(path=path, lanes=lanes, frame=frame, n_ways=len(lmap.lineStringLayer),
                       way_types=dict(counts), lanelet_map=lmap, ways=ways, load_errors=errors, scan=scan)



def way_ids(lane_id: str) -> list[int]:
    """The Lanelet2 line-string ids of a lane id ``way:a+b`` (a tile piece ``way:a+b#k`` too);
    ``[]`` for a lane that did not come from a Lanelet2 way."""
    if not lane_id.startswith("way:"):
        return []
    body = lane_id[4:].split("#", 1)[0]
    try:
        return [int(w) for w in body.split("+")]
    except ValueError:
        return []
