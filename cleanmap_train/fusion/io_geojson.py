"""GeoJSON I/O for lane maps and crowdsourced local maps (SPEC section 8, map input/output).

Coordinates must be metres in a projected (metric) CRS: lane errors are decimetres, which no
one should compute in degrees. A file with a legacy ``crs`` member naming a geographic CRS
(EPSG:4326, CRS84) is rejected, and so is a file without one whose coordinates all fit in
lon/lat ranges inside a box smaller than 0.5 units (a map of lane lines spans metres).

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
from pathlib import Path

import numpy as np

from ..config import read_json
from .maps import LaneLine, LocalMap, MapError

GEOGRAPHIC_CRS = ("EPSG:4326", "CRS84", "OGC:1.3:CRS84", "EPSG::4326", "EPSG:4258", "EPSG:4979")


def _load(path: Path) -> dict:
    if not path.is_file():
        raise MapError(f"{path}: no such GeoJSON file")
    data = read_json(path, MapError)
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection" or not isinstance(data.get("features"), list):
        raise MapError(f"{path}: expected a GeoJSON FeatureCollection with a 'features' list")
    crs = data.get("crs")
    if isinstance(crs, dict):
        name = str((crs.get("properties") or {}).get("name", ""))
        if any(name.upper().endswith(g.upper()) for g in GEOGRAPHIC_CRS):
            raise MapError(f"{path}: CRS {name} is geographic (degrees); project the map to metres first")
    return data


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
        if a.ndim != 2 or a.shape[1] < 2:
            raise MapError(f"{path}: feature {i} part {k}: coordinates must be [x, y(, z)] positions, got shape {a.shape}")
        bad = ~np.isfinite(a[:, :2]).all(axis=1)
        if bad.any():
            raise MapError(f"{path}: feature {i} vertex {int(np.flatnonzero(bad)[0])} is not finite")
        out.append(a[:, :2])
    return out


def _check_metric(path: Path, data: dict, arrays: list[np.ndarray]) -> None:
    if data.get("crs") or not arrays:
        return
    allp = np.concatenate(arrays)
    lon_lat = (np.abs(allp[:, 0]) <= 180).all() and (np.abs(allp[:, 1]) <= 90).all()
    if lon_lat and np.ptp(allp[:, 0]) < 0.5 and np.ptp(allp[:, 1]) < 0.5:
        raise MapError(f"{path}: coordinates look like lon/lat degrees (all within a "
                       f"{np.ptp(allp[:, 0]):.4f} x {np.ptp(allp[:, 1]):.4f} box); project the map to metres first")


def read_lane_map(path) -> tuple[list[LaneLine], dict[str, str]]:
    """Lane lines from a GeoJSON file, and ``{lane id: link area}`` for lanes that name one."""
    path = Path(path)
    data = _load(path)
    lanes, areas, arrays = [], {}, []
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
            lanes.append(LaneLine(lid, pts, str(props.get("type", "lane")), str(props.get("subtype", ""))))
            arrays.append(pts)
            if props.get("link_area") is not None:
                areas[lid] = str(props["link_area"])
    if not lanes:
        raise MapError(f"{path}: no lane lines (LineString features)")
    _check_metric(path, data, arrays)
    return lanes, areas


def _as_list(path: Path, i: int, name: str, value) -> list[float]:
    if not isinstance(value, list) or not value:
        raise MapError(f"{path}: feature {i}: {name} must be a non-empty list of numbers")
    try:
        return [float(v) for v in value]
    except (TypeError, ValueError):
        raise MapError(f"{path}: feature {i}: {name} holds a non-number: {value!r}") from None


def read_local_maps(path) -> list[LocalMap]:
    """Local maps from a GeoJSON file (see the module docstring for the properties)."""
    path = Path(path)
    data = _load(path)
    groups: dict[tuple[str, str], dict] = defaultdict(lambda: {"pts": [], "img": [], "meta": {}, "features": []})
    arrays = []
    for i, f in enumerate(data["features"]):
        parts = _coords(path, i, f, ("LineString", "MultiPoint", "Point"))
        props = f.get("properties") or {}
        for key in ("link_area", "local_map_id"):
            if props.get(key) is None:
                raise MapError(f"{path}: feature {i} has no {key!r} property")
        g = groups[(str(props["link_area"]), str(props["local_map_id"]))]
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
        g["pts"].append(pts)
        g["img"].append(img)
        arrays.append(pts)
    if not groups:
        raise MapError(f"{path}: no local-map features")
    _check_metric(path, data, arrays)
    out = []
    for (area, mid), g in groups.items():
        if "image_confidences" not in g["meta"]:
            raise MapError(f"{path}: local map {mid} (link area {area}, features {g['features']}) has neither "
                           f"'confidence' nor 'image_confidences'")
        try:
            out.append(LocalMap(mid, area, np.concatenate(g["pts"]), np.concatenate(g["img"]).astype(np.int64),
                                np.asarray(g["meta"]["image_confidences"]), source_id=g["meta"].get("source_id", ""),
                                timestamps=g["meta"].get("timestamps")))
        except MapError as e:
            raise MapError(f"{path}: {e}") from None
    return out


def lanes_to_features(lanes: list[LaneLine], properties: dict[str, dict] | None = None) -> list[dict]:
    """GeoJSON ``LineString`` features of lanes (``properties[lane.id]`` merged in)."""
    feats = []
    for lane in lanes:
        props = {"lane_id": lane.id, "type": lane.type}
        if lane.subtype:
            props["subtype"] = lane.subtype
        props.update((properties or {}).get(lane.id, {}))
        feats.append({"type": "Feature", "properties": props,
                      "geometry": {"type": "LineString", "coordinates": np.round(lane.points, 4).tolist()}})
    return feats


def write_lane_map(path, lanes: list[LaneLine] | None = None, *, properties: dict[str, dict] | None = None,
                   features: list[dict] | None = None, crs: str | None = None) -> Path:
    """Write lanes (or ready ``features``) as a GeoJSON FeatureCollection in metres."""
    path = Path(path)
    data: dict = {"type": "FeatureCollection",
                  "features": (features or []) + lanes_to_features(lanes or [], properties)}
    if crs:
        data["crs"] = {"type": "name", "properties": {"name": crs}}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))
    return path


def local_maps_to_features(local_maps: list[LocalMap]) -> list[dict]:
    """One ``MultiPoint`` feature per local map, with per-vertex ``image_index``."""
    feats = []
    for m in local_maps:
        props = {"link_area": m.link_area, "local_map_id": m.id, "image_confidences": m.image_confidences.round(4).tolist(),
                 "image_index": m.image_index.tolist(), "source_id": m.source_id}
        if m.timestamps is not None:
            props["timestamps"] = m.timestamps.round(3).tolist()
        feats.append({"type": "Feature", "properties": props,
                      "geometry": {"type": "MultiPoint", "coordinates": np.round(m.points, 4).tolist()}})
    return feats
