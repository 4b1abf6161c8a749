"""Lanelet2 maps out: the updated map written back as a Lanelet2 OSM file in latitude/longitude.

CleanMAP's map update shifts, deletes and adds lane lines of the prior. This module applies those
changes to a fresh copy of the prior loaded by ``lanelet2`` and writes it with the library's
writer (``lanelet2.io.writeRobust``, the map's own projector, so node positions come back in
latitude/longitude):

- **shift**: every point of the lane line's ways moves by the offset. Points are shared in
  Lanelet2, so what is built on them (the lanelets the line bounds, a stop line ending on it)
  moves with them and the map's topology stays intact.
- **delete**: the painted line is gone but a lanelet may still need it as its bound, so the way
  stays and becomes ``type=virtual`` (Lanelet2's boundary without marking), tagged
  ``cleanmap:change=delete`` and ``cleanmap:old_type``.
- **add**: a new ``line_thin`` way with new points and ids above every id in the file, tagged
  ``cleanmap:change=add``.

Moved or new points get consistent copies of the planar coordinate tags some tools keep beside
latitude/longitude (``local_x``/``local_y`` of Autoware, ``x``/``y``): the map's own affine relation
between those tags and the projector's metres is fitted over all its nodes and applied (Autoware's
``mgrs_code`` is recomputed where the map follows the 100 m MGRS rule).

The prior's broken elements (``Lanelet2Map.dropped``: a way with a missing node, a relation built
on one) are left out of the written file and listed in ``Lanelet2WriteReport.left_out``. What the
library does not keep, and this module puts back after it wrote the file: elements it
could not load (regulatory elements of types it does not implement, with the relation members
pointing at them), tags equal to its defaults (``ele=0``), and header elements such as
``<geoReference>`` or ``MetaInfo``. Editor bookkeeping attributes (``action``, ``timestamp``) are not
kept.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from .io_lanelet2 import Lanelet2Map, load_lanelet_map, way_ids
from .maps import LaneLine, MapChange, MapError

COORDINATE_TAGS = (("local_x", "local_y"), ("x", "y"))


@dataclass
class Lanelet2WriteReport:
    """What :func:`write_lanelet2` changed and restored."""

    path: Path
    shifted_ways: list[int] = field(default_factory=list)
    moved_points: int = 0
    deleted_ways: list[int] = field(default_factory=list)
    added_ways: list[int] = field(default_factory=list)
    restored_elements: int = 0
    restored_members: int = 0
    restored_tags: int = 0
    coordinate_tags: dict[str, float] = field(default_factory=dict)  # tag pair -> fit RMS (m)
    notes: list[str] = field(default_factory=list)
    #: broken elements of the prior left out of the written map ("way 102")
    left_out: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"path": str(self.path), "shifted_ways": self.shifted_ways, "moved_points": self.moved_points,
                "deleted_ways": self.deleted_ways, "added_ways": self.added_ways,
                "restored_elements": self.restored_elements, "restored_members": self.restored_members,
                "restored_tags": self.restored_tags, "coordinate_tags_fit_rms_m": self.coordinate_tags,
                "left_out": self.left_out, "notes": self.notes}


def _coordinate_fits(lmap, report: Lanelet2WriteReport) -> dict[tuple[str, str], np.ndarray]:
    """Per tag pair present on the map's points: the 2x3 affine map from metres to the tags."""
    fits = {}
    pts = list(lmap.pointLayer)
    for kx, ky in COORDINATE_TAGS:
        rows, vals = [], []
        for p in pts:
            a = p.attributes
            if kx in a and ky in a:
                try:
                    vals.append((float(a[kx]), float(a[ky])))
                    rows.append((p.x, p.y, 1.0))
                except ValueError:
                    continue
        if len(rows) >= 3:
            m, *_ = np.linalg.lstsq(np.array(rows), np.array(vals), rcond=None)
            rms = float(np.sqrt(np.mean(np.sum((np.array(rows) @ m - np.array(vals)) ** 2, axis=1))))
            fits[(kx, ky)] = m.T
            report.coordinate_tags[f"{kx}/{ky}"] = round(rms, 5)
            if rms > 0.05:
                report.notes.append(f"tags {kx}/{ky} follow the map's metres only to {rms:.3f} m RMS")
    return fits


def _mgrs_rule_holds(lmap) -> bool:
    n = ok = 0
    for p in lmap.pointLayer:
        a = p.attributes
        if "mgrs_code" in a and "local_x" in a and "local_y" in a:
            n += 1
            try:
                cell = f"{int(float(a['local_x']) // 100):03d}{int(float(a['local_y']) // 100):03d}"
            except ValueError:  # a non-numeric local_x/local_y: this point does not follow the rule
                continue
            ok += a["mgrs_code"][-6:] == cell
    return n > 0 and ok == n


def _set_coordinate_tags(point, old_xy, fits, mgrs: bool, template=None) -> None:
    a = point.attributes
    src = template.attributes if template is not None else a
    for (kx, ky), m in fits.items():
        if template is None and not (kx in a and ky in a):
            continue
        if template is not None and not (kx in src and ky in src):
            continue
        new = m @ np.array([point.x, point.y, 1.0])
        if template is None:  # a moved point: old tag value + the fitted linear part of the displacement
            d = m[:, :2] @ (np.array([point.x, point.y]) - old_xy)
            new = np.array([float(a[kx]), float(a[ky])]) + d
        a[kx], a[ky] = f"{new[0]:.4f}", f"{new[1]:.4f}"
    if mgrs and "mgrs_code" in src and "local_x" in a and "local_y" in a:
        prefix = src["mgrs_code"][:-6]
        a["mgrs_code"] = f"{prefix}{int(float(a['local_x']) // 100):03d}{int(float(a['local_y']) // 100):03d}"


def apply_changes(lmap, changes: list[MapChange], prior: Lanelet2Map, report: Lanelet2WriteReport,
                  *, next_id: int) -> None:
    """Apply shift / delete / add changes (lane ids of ``prior.lanes``) to the LaneletMap ``lmap``."""
    from lanelet2.core import AttributeMap, LineString3d, Point3d

    fits = _coordinate_fits(lmap, report)
    mgrs = _mgrs_rule_holds(lmap)
    offsets: dict[int, list[np.ndarray]] = {}
    for c in changes:
        ids = prior.ways.get(c.lane_id) or way_ids(c.lane_id)
        if c.kind in ("shift", "delete") and not ids:
            raise MapError(f"{prior.path}: change {c.kind} names lane {c.lane_id!r}, which is not a way of the map")
        for wid in ids if c.kind != "add" else []:
            if not lmap.lineStringLayer.exists(wid):
                raise MapError(f"{prior.path}: change {c.kind} of lane {c.lane_id}: way {wid} is not in the map")
        if c.kind == "shift":
            for wid in ids:
                ls = lmap.lineStringLayer.get(wid)
                for p in ls:
                    offsets.setdefault(int(p.id), []).append(np.asarray(c.offset, dtype=np.float64))
                report.shifted_ways.append(wid)
        elif c.kind == "delete":
            for wid in ids:
                a = lmap.lineStringLayer.get(wid).attributes
                a["cleanmap:old_type"] = a["type"] if "type" in a else ""
                a["type"] = "virtual"
                a["cleanmap:change"] = "delete"
                report.deleted_ways.append(wid)
    for pid, offs in offsets.items():
        p = lmap.pointLayer.get(pid)
        old = np.array([p.x, p.y])
        d = np.mean(offs, axis=0)
        if len(offs) > 1 and np.ptp(np.array(offs), axis=0).max() > 1e-6:
            report.notes.append(f"point {pid} lies on {len(offs)} shifted lines: moved by their mean offset")
        p.x, p.y = float(old[0] + d[0]), float(old[1] + d[1])
        _set_coordinate_tags(p, old, fits, mgrs)
    report.moved_points = len(offsets)
    template = next(iter(lmap.pointLayer), None)
    for c in changes:
        if c.kind != "add":
            continue
        if c.geometry is None or len(c.geometry) < 2:
            raise MapError(f"{prior.path}: added lane {c.lane_id} has no geometry")
        pts = []
        for x, y in np.asarray(c.geometry, dtype=np.float64)[:, :2]:
            p = Point3d(next_id, float(x), float(y), 0.0)
            next_id += 1
            if template is not None:
                _set_coordinate_tags(p, None, fits, mgrs, template=template)
            pts.append(p)
        attrs = AttributeMap({"type": "line_thin", "cleanmap:change": "add", "cleanmap:source": c.lane_id})
        ls = LineString3d(next_id, pts, attrs)
        lmap.add(ls)
        report.added_ways.append(next_id)
        next_id += 1


def _int_id(e) -> int | None:
    try:
        return int(e.get("id"))
    except (TypeError, ValueError):
        return None


def _members(e) -> list[tuple]:
    return [(m.tag, m.get("type"), m.get("ref"), m.get("role")) for m in e if m.tag in ("member", "nd")]


def restore_dropped(original: Path, written: Path, report: Lanelet2WriteReport,
                    skip: set[tuple[str, int]] = frozenset()) -> None:
    """Put back what the library's writer left out (see the module docstring), in place.

    ``skip``: ``(kind, id)`` of the prior's broken elements (``Lanelet2Map.dropped_ids``); they are
    neither put back nor kept in the written file (the library may have kept them emptied)."""
    a = ET.parse(original).getroot()
    tree = ET.parse(written)
    b = tree.getroot()
    kinds = ("node", "way", "relation")
    for e in [e for e in b if e.tag in kinds and (e.tag, _int_id(e)) in skip]:
        b.remove(e)
        report.left_out.append(f"{e.tag} {e.get('id')}")
    headers = [c for c in a if c.tag not in kinds]
    for i, h in enumerate(headers):
        if b.find(h.tag) is None:
            b.insert(i, h)
            report.restored_elements += 1
    for kind in kinds:
        have = {e.get("id"): e for e in b.iter(kind)}
        for e in a.iter(kind):
            if e.get("action") == "delete" or (kind, _int_id(e)) in skip:
                continue
            out = have.get(e.get("id"))
            if out is None:
                b.append(e)
                report.restored_elements += 1
                continue
            tags = {t.get("k") for t in out.iter("tag")}
            for t in e.iter("tag"):
                if t.get("k") not in tags:
                    out.append(t)
                    report.restored_tags += 1
            if kind == "relation":
                before, after = _members(e), _members(out)
                lost = Counter(before) - Counter(after)
                if lost:
                    for m in [m for m in out if m.tag == "member"]:
                        out.remove(m)
                    keep_tags = [t for t in out if t.tag == "tag"]
                    for t in keep_tags:
                        out.remove(t)
                    for m in e:
                        if m.tag == "member":
                            out.append(m)
                    for t in keep_tags:
                        out.append(t)
                    report.restored_members += sum(lost.values())
    ET.indent(tree, space="  ")
    tree.write(written, encoding="utf-8", xml_declaration=True)


def write_lanelet2(path, prior: Lanelet2Map, changes: list[MapChange] = ()) -> Lanelet2WriteReport:
    """Write ``prior`` with ``changes`` applied as a Lanelet2 OSM file (see the module docstring).

    ``changes`` name lanes of ``prior.lanes`` (``MapChange.lane_id``; an ``add`` carries its geometry
    in ``prior.frame`` metres). Returns what was changed and restored.
    """
    from lanelet2.io import writeRobust

    path = Path(path)
    report = Lanelet2WriteReport(path)
    lmap, _ = load_lanelet_map(prior.path, prior.frame)
    next_id = max(prior.scan.max_id if prior.scan else 0,
                  max((int(e.id) for layer in (lmap.pointLayer, lmap.lineStringLayer, lmap.laneletLayer,
                                                lmap.areaLayer, lmap.regulatoryElementLayer) for e in layer),
                      default=0)) + 1
    apply_changes(lmap, list(changes), prior, report, next_id=next_id)
    with atomic_path(path) as tmp:  # .NAME.*.tmp beside it: a killed run's leftover goes with the next write
        tmp_osm = tmp.with_name(tmp.name + ".osm")  # lanelet2 picks its writer by the suffix
        try:
            try:
                writeRobust(str(tmp_osm), lmap, prior.frame.projector)
            except RuntimeError as e:  # pugixml says only that it failed (a full disk, a size limit)
                if "failed to write" not in str(e):
                    raise
                raise OSError(f"lanelet2 could not write it: {e}") from None
            restore_dropped(prior.path, tmp_osm, report, skip=prior.dropped_ids)
            tmp_osm.replace(tmp)
        finally:
            tmp_osm.unlink(missing_ok=True)
    return report


def lanes_from_changes(changes: list[MapChange]) -> list[LaneLine]:
    """The added lanes of ``changes`` as lane lines (for reports)."""
    return [LaneLine(c.lane_id, c.geometry, "added") for c in changes if c.kind == "add" and c.geometry is not None]
