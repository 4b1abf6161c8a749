"""GeoJSON I/O for lane maps and crowdsourced local maps (CleanMAP's map input and output).

Coordinates follow RFC 7946: WGS84 longitude, latitude (degrees), so QGIS, geopandas and map
viewers place the file where the map lies. The fusion itself works in metres of a
:class:`~.geo.GeoFrame` (lane errors are decimetres): readers project lon/lat into the caller's
frame, writers project back. Local metres are written only on request (``local_metres=True``),
and such a file says so in the foreign member ``"cleanmap:frame": {"origin": [lat, lon],
"projection": "utm"}`` (``"origin": null`` for a map with no place on Earth), which the readers
use to convert it. A file without that member is WGS84; one whose coordinates cannot be
lon/lat of a lane map (out of range, or spread over more than 1 degree) is rejected, and so is
the obsolete ``crs`` member naming a projected CRS (converting it would need a CRS library). A
vertex with a non-finite value in any axis, or an absurd one (an elevation outside the range of
``io_lanelet2.ELEVATION_RANGE``, a planar coordinate beyond 10^8 m), is an error naming the feature.
Files are written atomically (:mod:`cleanmap_train.atomic`).

Lane maps (a prior, a ground truth, an updated map): ``LineString`` / ``MultiLineString``
features; properties ``lane_id`` (or ``id``), ``type``, ``subtype``, and optionally
``link_area`` (the link area a lane belongs to).

Local maps: ``LineString`` / ``MultiPoint`` / ``Point`` features with properties
``link_area`` and ``local_map_id`` (required) and either ``confidence`` (the map's mean score:
then the map counts as one image) or ``image_confidences`` (a list, one score per image) with
``image_index`` (an int for the whole feature, or a list with one per vertex). Optional:
``source_id``, ``timestamps`` (seconds, one per image). Several features with the same
``(link_area, local_map_id)`` form one local map; map-level properties given on more than one
of them must agree.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import atomic
from ..config import read_json
from .geo import GeoFrame
from .io_lanelet2 import ELEVATION_RANGE, PLANAR_MAX
from .maps import LaneLine, LocalMap, MapError

FRAME_MEMBER = "cleanmap:frame"
GEOGRAPHIC_CRS = ("EPSG:4326", "CRS84", "OGC:1.3:CRS84", "EPSG::4326", "EPSG:4258", "EPSG:4979")
MAX_LONLAT_EXTENT_DEG = 1.0


@dataclass
class FileFrame:
    """How a GeoJSON file's coordinates are to be read: lon/lat, or metres of ``frame``."""

    lonlat: bool
    frame: GeoFrame | None = None  # for metres: the file's frame (None: no place on Earth)


def _load(path: Path) -> tuple[dict, FileFrame]:
    if not path.is_file():
        raise MapError(f"{path}: no such GeoJSON file")
    data = read_json(path, MapError)
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection" or not isinstance(data.get("features"), list):
        raise MapError(f"{path}: expected a GeoJSON FeatureCollection with a 'features' list")
    if FRAME_MEMBER in data:
        member = data[FRAME_MEMBER]
        if not isinstance(member, dict) or "origin" not in member:
            raise MapError(f"{path}: {FRAME_MEMBER} must be {{'origin': [lat, lon] or null, 'projection': ...}}")
        if member["origin"] is None:
            return data, FileFrame(False, None)
        try:
            return data, FileFrame(False, GeoFrame.from_json(member, f"{path}: {FRAME_MEMBER}"))
        except ValueError as e:
            raise MapError(str(e)) from None
    crs = data.get("crs")
    if isinstance(crs, dict):
        name = str((crs.get("properties") or {}).get("name", ""))
        if not any(name.upper().endswith(g.upper()) for g in GEOGRAPHIC_CRS):
            raise MapError(f"{path}: crs {name or crs!r} is a projected CRS (the obsolete GeoJSON 2008 member); "
                           f"write WGS84 lon/lat (RFC 7946) or local metres with a {FRAME_MEMBER!r} member")
    return data, FileFrame(True)


def _coords(path: Path, i: int, feature, allowed: tuple[str, ...]) -> list[np.ndarray]:
    if not isinstance(feature, dict) or not isinstance(feature.get("geometry"), dict):
        raise MapError(f"{path}: feature {i} has no geometry")
    g = feature["geometry"]
    kind = g.get("type")
    if kind not in allowed:
        raise MapError(f"{path}: feature {i} has geometry type {kind!r}; expected one of {', '.join(allowed)}")
    raw = g.get("coordinates")
    parts = raw if kind in ("MultiLineString",) else [raw] if kind != "Point" else [[raw]]
    out = []
    for k, part in enumerate(parts):
        try:
            a = np.asarray(part, dtype=np.float64)
        except (TypeError, ValueError):
            raise MapError(f"{path}: feature {i} part {k} has non-numeric or ragged coordinates") from None
        if a.size == 0:
            a = a.reshape(0, 2)
        if a.ndim != 2 or a.shape[1] < 2:
            raise MapError(f"{path}: feature {i} part {k}: coordinates must be [x, y(, z)] positions, got shape {a.shape}")
        bad = ~np.isfinite(a).all(axis=1)  # every axis, the elevation too
        if bad.any():
            raise MapError(f"{path}: feature {i} vertex {int(np.flatnonzero(bad)[0])} is not finite")
        lo, hi = ELEVATION_RANGE
        bad = (np.abs(a[:, :2]) > PLANAR_MAX).any(axis=1) | ((a[:, 2:3] < lo) | (a[:, 2:3] > hi)).any(axis=1)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise MapError(f"{path}: feature {i} vertex {k} {a[k].tolist()} is not a position (|x|, |y| at most "
                           f"{PLANAR_MAX:g}, elevation in {lo:g}..{hi:g} m)")
        out.append(a[:, :2])
    return out


def _check_lonlat(path: Path, arrays: list[np.ndarray]) -> None:
    allp = np.concatenate(arrays)
    bad = (np.abs(allp[:, 0]) > 180) | (np.abs(allp[:, 1]) > 90)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise MapError(f"{path}: coordinate {allp[k].tolist()} is not WGS84 lon/lat (RFC 7946); a file in local "
                       f"metres must carry a {FRAME_MEMBER!r} member")
    ext = float(max(np.ptp(allp[:, 0]), np.ptp(allp[:, 1])))
    if ext > MAX_LONLAT_EXTENT_DEG:
        raise MapError(f"{path}: as WGS84 lon/lat (RFC 7946) the coordinates span {ext:.3g} degrees, not a lane map; "
                       f"a file in local metres must carry a {FRAME_MEMBER!r} member")


def _projected(path: Path, frame: GeoFrame, project):
    """``project()``, a projection into ``frame``; the projector's refusal of a point outside its
    zone (longitude and latitude swapped, a file of another place) is a :class:`MapError`."""
    try:
        return project()
    except RuntimeError as e:
        raise MapError(f"{path}: a point lies too far from the map's frame ({frame.describe()}) to project: {e}; "
                       "are longitude and latitude swapped (RFC 7946 is [lon, lat]), or is the file of another "
                       "place?") from None


def _to_frame(path: Path, ff: FileFrame, arrays: list[np.ndarray], frame: GeoFrame | None
              ) -> tuple[list[np.ndarray], GeoFrame | None]:
    """The coordinate arrays in metres of ``frame`` (or of a frame derived from the file)."""
    if not arrays:
        return arrays, frame
    if ff.lonlat:
        _check_lonlat(path, arrays)
        allp = np.concatenate(arrays)
        if frame is None:
            frame = GeoFrame(float(allp[:, 1].mean()), float(allp[:, 0].mean()))
        xy = _projected(path, frame, lambda: frame.to_local(allp[:, 1], allp[:, 0])[:, :2])
    elif ff.frame is None:
        if frame is not None:
            raise MapError(f"{path}: the file is in local metres with no place on Earth ({FRAME_MEMBER} origin null); "
                           f"it cannot be combined with a geo-referenced map ({frame.describe()})")
        return arrays, None
    else:
        if frame is None:
            return arrays, ff.frame
        xy = _projected(path, frame, lambda: frame.convert_from(ff.frame, np.concatenate(arrays)))
    cuts = np.cumsum([len(a) for a in arrays])[:-1]
    return np.split(xy, cuts), frame


@dataclass
class LaneMapFile:
    """Lanes of a GeoJSON lane map in metres of ``frame``; ``link_areas[lane id]`` where given."""

    lanes: list[LaneLine]
    link_areas: dict[str, str]
    frame: GeoFrame | None


@dataclass
class LocalMapsFile:
    """Local maps of a GeoJSON file in metres of ``frame``."""

    local_maps: list[LocalMap]
    frame: GeoFrame | None


def read_lane_map(path, frame: GeoFrame | None = None) -> LaneMapFile:
    """Lane lines of a GeoJSON file in metres of ``frame`` (default: the file's frame, or one about
    its mean position for a lon/lat file), and ``{lane id: link area}`` for lanes that name one."""
    path = Path(path)
    data, ff = _load(path)
    metas, arrays = [], []
    seen: set[str] = set()
    for i, f in enumerate(data["features"]):
        parts = _coords(path, i, f, ("LineString", "MultiLineString"))
        props = f.get("properties") or {}
        base = str(props.get("lane_id", props.get("id", f.get("id", f"lane{i}"))))
        for k, pts in enumerate(parts):
            lid = base if len(parts) == 1 else f"{base}#{k}"
            if lid in seen:
                raise MapError(f"{path}: feature {i}: lane id {lid!r} appears more than once")
            seen.add(lid)
            if len(pts) < 2:
                raise MapError(f"{path}: feature {i} (lane {lid}) has {len(pts)} vertex; a lane line needs 2")
            metas.append((lid, props))
            arrays.append(pts)
    if not metas:
        raise MapError(f"{path}: no lane lines (LineString features)")
    arrays, frame = _to_frame(path, ff, arrays, frame)
    lanes, areas = [], {}
    for (lid, props), pts in zip(metas, arrays, strict=True):
        lanes.append(LaneLine(lid, pts, str(props.get("type", "lane")), str(props.get("subtype", ""))))
        if props.get("link_area") is not None:
            areas[lid] = str(props["link_area"])
    return LaneMapFile(lanes, areas, frame)


def _as_list(path: Path, i: int, name: str, value) -> list[float]:
    if not isinstance(value, list) or not value:
        raise MapError(f"{path}: feature {i}: {name} must be a non-empty list of numbers")
    try:
        return [float(v) for v in value]
    except (TypeError, ValueError):
        raise MapError(f"{path}: feature {i}: {name} holds a non-number: {value!r}") from None


def read_local_maps(path, frame: GeoFrame | None = None) -> LocalMapsFile:
    """Local maps from a GeoJSON file (see the module docstring) in metres of ``frame``."""
    path = Path(path)
    data, ff = _load(path)
    groups: dict[tuple[str, str], dict] = defaultdict(lambda: {"n": [], "img": [], "meta": {}, "features": []})
    area_of: dict[str, tuple[str, int]] = {}  # local map id -> (its link area, its first feature)
    arrays = []
    for i, f in enumerate(data["features"]):
        parts = _coords(path, i, f, ("LineString", "MultiPoint", "Point"))
        props = f.get("properties") or {}
        for key in ("link_area", "local_map_id"):
            if props.get(key) is None:
                raise MapError(f"{path}: feature {i} has no {key!r} property")
        area, mid = str(props["link_area"]), str(props["local_map_id"])
        first_area, first = area_of.setdefault(mid, (area, i))
        if first_area != area:  # one traversal fused into two areas would count its lanes twice
            raise MapError(f"{path}: feature {i}: local map {mid} is in link area {area}, but feature {first} put it "
                           f"in link area {first_area}; a local map belongs to one link area (give each part its "
                           "own local_map_id)")
        g = groups[(area, mid)]
        g["features"].append(i)
        meta = {}
        if "image_confidences" in props:
            meta["image_confidences"] = _as_list(path, i, "image_confidences", props["image_confidences"])
        elif "confidence" in props:
            try:
                meta["image_confidences"] = [float(props["confidence"])]
            except (TypeError, ValueError):
                raise MapError(f"{path}: feature {i}: confidence {props['confidence']!r} is not a number") from None
        if "timestamps" in props:
            meta["timestamps"] = _as_list(path, i, "timestamps", props["timestamps"])
        if "source_id" in props:
            meta["source_id"] = str(props["source_id"])
        for key, value in meta.items():
            if key in g["meta"] and g["meta"][key] != value:
                raise MapError(f"{path}: feature {i}: {key} differs from an earlier feature of local map "
                               f"{props['local_map_id']} (link area {props['link_area']})")
            g["meta"][key] = value
        pts = np.concatenate(parts)
        idx = props.get("image_index", 0)
        if isinstance(idx, list):
            if len(idx) != len(pts):
                raise MapError(f"{path}: feature {i}: {len(idx)} image_index values for {len(pts)} vertices")
            img = np.asarray(idx)
        else:
            img = np.full(len(pts), idx)
        if not np.issubdtype(img.dtype, np.integer):
            raise MapError(f"{path}: feature {i}: image_index must be integers, got {idx!r}")
        g["n"].append(len(arrays))
        g["img"].append(img)
        arrays.append(pts)
    if not groups:
        raise MapError(f"{path}: no local-map features")
    arrays, frame = _to_frame(path, ff, arrays, frame)
    out = []
    for (area, mid), g in groups.items():
        if "image_confidences" not in g["meta"]:
            raise MapError(f"{path}: local map {mid} (link area {area}, features {g['features']}) has neither "
                           f"'confidence' nor 'image_confidences'")
        try:
            out.append(LocalMap(mid, area, np.concatenate([arrays[k] for k in g["n"]]),
                                np.concatenate(g["img"]).astype(np.int64),
                                np.asarray(g["meta"]["image_confidences"]), source_id=g["meta"].get("source_id", ""),
                                timestamps=g["meta"].get("timestamps")))
        except MapError as e:
            raise MapError(f"{path}: {e}") from None
    return LocalMapsFile(out, frame)


def _out_coords(points: np.ndarray, frame: GeoFrame | None, local_metres: bool) -> list:
    """Coordinates to write: lon/lat (8 decimals, about 1 mm) or metres (4 decimals)."""
    if frame is not None and not local_metres:
        g = frame.to_geo(points)
        return np.round(g[:, [1, 0]], 8).tolist()
    return np.round(np.asarray(points)[:, :2], 4).tolist()


def lanes_to_features(lanes: list[LaneLine], properties: dict[str, dict] | None = None, *,
                      frame: GeoFrame | None = None, local_metres: bool = False) -> list[dict]:
    """GeoJSON ``LineString`` features of lanes (``properties[lane.id]`` merged in), in lon/lat when
    ``frame`` is given (else, or with ``local_metres``, in metres)."""
    feats = []
    for lane in lanes:
        props = {"lane_id": lane.id, "type": lane.type}
        if lane.subtype:
            props["subtype"] = lane.subtype
        props.update((properties or {}).get(lane.id, {}))
        feats.append({"type": "Feature", "properties": props,
                      "geometry": {"type": "LineString", "coordinates": _out_coords(lane.points, frame, local_metres)}})
    return feats


def _write(path, features: list[dict], frame: GeoFrame | None, local_metres: bool, extra: dict | None) -> Path:
    path = Path(path)
    data: dict = {"type": "FeatureCollection"}
    if frame is None or local_metres:
        data[FRAME_MEMBER] = frame.to_json() if frame is not None else {"origin": None}
    data.update(extra or {})
    data["features"] = features
    atomic.write_text(path, json.dumps(data))  # all or nothing: a killed run leaves no cut-short map
    return path


def write_lane_map(path, lanes: list[LaneLine] | None = None, *, frame: GeoFrame | None = None,
                   local_metres: bool = False, properties: dict[str, dict] | None = None,
                   features: list[dict] | None = None, extra: dict | None = None) -> Path:
    """Write lanes (and ready ``features``, made by :func:`lanes_to_features` with the same ``frame``
    and ``local_metres``) as a GeoJSON FeatureCollection: WGS84 lon/lat when ``frame`` is given,
    else local metres with the frame member. ``extra``: further top-level members."""
    feats = (features or []) + lanes_to_features(lanes or [], properties, frame=frame, local_metres=local_metres)
    return _write(path, feats, frame, local_metres, extra)


def local_maps_to_features(local_maps: list[LocalMap], *, frame: GeoFrame | None = None,
                           local_metres: bool = False) -> list[dict]:
    """One ``MultiPoint`` feature per local map, with per-vertex ``image_index``."""
    feats = []
    for m in local_maps:
        props = {"link_area": m.link_area, "local_map_id": m.id, "image_confidences": m.image_confidences.round(4).tolist(),
                 "image_index": m.image_index.tolist(), "source_id": m.source_id}
        if m.timestamps is not None:
            props["timestamps"] = m.timestamps.round(3).tolist()
        coords = _out_coords(m.points, frame, local_metres) if len(m.points) else []
        feats.append({"type": "Feature", "properties": props, "geometry": {"type": "MultiPoint", "coordinates": coords}})
    return feats


def write_local_maps(path, local_maps: list[LocalMap], *, frame: GeoFrame | None = None,
                     local_metres: bool = False) -> Path:
    """Write local maps as GeoJSON (lon/lat when ``frame`` is given, see :func:`write_lane_map`)."""
    return _write(path, local_maps_to_features(local_maps, frame=frame, local_metres=local_metres), frame,
                  local_metres, None)
