"""``cleanmap fusion``: the paper's fusion protocol (``reproduce``) and fusion of your own maps (``run``).

SPEC section 8. Thin: parsing and printing only; the work is in :mod:`cleanmap_train.fusion`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..config import ConfigError, apply_overrides, from_dict, load_yaml


def _typed(cls, config_path, overrides):
    from . import UsageError

    try:
        data = load_yaml(config_path) if config_path else {}
        return from_dict(cls, apply_overrides(data, overrides or []), source=str(config_path or "--set"))
    except ConfigError as e:
        raise UsageError(str(e)) from None


def register(sub) -> None:
    p = sub.add_parser("fusion", help="map fusion and update (SPEC section 8)",
                       description="Confidence-driven selection, ICP, DBSCAN fusion, map update and AME.")
    fsub = p.add_subparsers(dest="fusion_command", required=True, metavar="SUBCOMMAND")

    r = fsub.add_parser("reproduce", help="the paper's protocol on a Lanelet2 map with simulated local maps",
                        description="Tile a Lanelet2 map into link areas, modify the priors, simulate local maps, "
                                    "run every selection policy and write table.json, table.md, ame.png.")
    r.add_argument("--map", type=Path, required=True, help="Lanelet2 .osm file")
    r.add_argument("--out", type=Path, required=True, help="output directory")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--link-areas", type=int, default=6, help="number of link areas (default 6, as the paper)")
    r.add_argument("--maps-per-area", type=int, default=5, help="local maps per link area (default 5)")
    r.add_argument("--images-per-map", type=int, default=10, help="images per local map (default 10)")
    r.add_argument("--tile-length", type=float, default=None, help="link-area side in metres (default 50)")
    r.add_argument("--workers", type=int, default=1, help="parallel processes over link areas")
    r.add_argument("--config", type=Path, help="YAML with ReproduceConfig keys")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    r.add_argument("--no-plots", action="store_true")
    r.set_defaults(func=run_reproduce)

    u = fsub.add_parser("run", help="fuse your own local maps into a prior map",
                        description="Select local maps by confidence, align them to the prior, fuse, update; "
                                    "writes the updated map (GeoJSON) and a JSON report.")
    u.add_argument("--prior", type=Path, required=True, help="prior map: GeoJSON (metres) or Lanelet2 .osm")
    u.add_argument("--local-maps", type=Path, required=True, help="local maps GeoJSON (metres)")
    u.add_argument("--policy", default="seq3",
                   help="baseline, seq1, seq3, seq5, band, threshold, or k=..,band=..,threshold=..")
    u.add_argument("--out", type=Path, required=True, help="updated map, GeoJSON")
    u.add_argument("--report", type=Path, help="JSON report (default: OUT with .report.json)")
    u.add_argument("--ground-truth", type=Path, help="ground-truth lanes (GeoJSON) for AME and coverage")
    u.add_argument("--origin", help="LAT,LON of the metric frame when the prior is a Lanelet2 .osm")
    u.add_argument("--line-types", default="line_thin,line_thick",
                   help="way types read from a Lanelet2 prior, comma-separated (add road_border,curbstone "
                        "for road edges)")
    u.add_argument("--margin", type=float, default=20.0,
                   help="prior lanes within this many metres of a link area's points take part (default 20)")
    u.add_argument("--config", type=Path, help="YAML with FusionConfig keys")
    u.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    u.set_defaults(func=run_fusion)


def run_reproduce(args) -> int:
    from ..fusion import MapError, ReproduceConfig, reproduce
    from . import UsageError

    overrides = list(args.set)
    if args.tile_length is not None:
        overrides.append(f"tile_length={args.tile_length}")
    cfg = _typed(ReproduceConfig, args.config, overrides)
    for name, value in (("--link-areas", args.link_areas), ("--maps-per-area", args.maps_per_area),
                        ("--images-per-map", args.images_per_map), ("--workers", args.workers)):
        if value < 1:
            raise UsageError(f"{name} must be >= 1, got {value}")
    try:
        table = reproduce(args.map, args.out, seed=args.seed, n_link_areas=args.link_areas,
                          maps_per_area=args.maps_per_area, images_per_map=args.images_per_map,
                          workers=args.workers, config=cfg, plots=not args.no_plots)
    except (MapError, ValueError) as e:
        raise UsageError(str(e)) from None
    pols = table["policies"]
    print(table["data"])
    print("mean AME (m):  " + "  ".join(f"{p}={_f(table['mean']['ame'][p])}" for p in pols))
    print("mean coverage: " + "  ".join(f"{p}={_f(table['mean']['coverage'][p], 2)}" for p in pols))
    print("paper (their data) mean AME: " + "  ".join(f"{p}={v:.2f}" for p, v in table["paper"]["mean"].items()))
    print(f"wrote {args.out}/table.json, table.md" + ("" if args.no_plots else ", ame.png, link_area.png"))
    return 0


def _f(v, digits=3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _read_prior(args):
    from ..fusion import read_lane_map, read_lanelet2
    from . import UsageError

    if args.prior.suffix.lower() == ".osm":
        origin = None
        if args.origin:
            try:
                lat, lon = (float(v) for v in args.origin.split(","))
            except ValueError:
                raise UsageError(f"--origin: expected LAT,LON, got {args.origin!r}") from None
            origin = (lat, lon)
        types = tuple(t.strip() for t in args.line_types.split(",") if t.strip())
        return read_lanelet2(args.prior, origin=origin, line_types=types).lanes, {}
    return read_lane_map(args.prior)


def run_fusion(args) -> int:
    from ..fusion import (
        FusionConfig,
        LinkArea,
        MapError,
        fuse_link_area,
        parse_policy,
        read_lane_map,
        read_local_maps,
    )
    from ..fusion.io_geojson import lanes_to_features, write_lane_map
    from . import UsageError

    cfg = _typed(FusionConfig, args.config, args.set)
    try:
        policy = parse_policy(args.policy)
        prior, prior_area = _read_prior(args)
        local = read_local_maps(args.local_maps)
        gt = read_lane_map(args.ground_truth)[0] if args.ground_truth else None
    except (MapError, ValueError) as e:
        raise UsageError(str(e)) from None
    by_area: dict[str, list] = {}
    for m in local:
        by_area.setdefault(m.link_area, []).append(m)
    claimed: dict[str, str] = {}
    features, report = [], {"policy": policy.name, "rule": policy.describe(), "link_areas": {}, "notes": []}
    for area_id, maps in by_area.items():
        pts = np.concatenate([m.points for m in maps if len(m.points)] or [np.zeros((0, 2))])
        if len(pts) == 0:
            report["notes"].append(f"link area {area_id}: its local maps hold no points; skipped")
            continue
        lo, hi = pts.min(axis=0) - args.margin, pts.max(axis=0) + args.margin

        def near(lane, lo=lo, hi=hi):
            return bool(((lane.points >= lo) & (lane.points <= hi)).all(axis=1).any())

        mine = [lane for lane in prior if prior_area.get(lane.id, area_id) == area_id and near(lane)]
        for lane in mine:
            if lane.id in claimed:
                report["notes"].append(f"prior lane {lane.id} lies in link areas {claimed[lane.id]} and {area_id}; "
                                       f"the update of {claimed[lane.id]} is kept")
        mine = [lane for lane in mine if lane.id not in claimed]
        claimed.update({lane.id: area_id for lane in mine})
        area_gt = [lane for lane in gt if near(lane)] if gt else None
        try:
            result = fuse_link_area(LinkArea(area_id, mine, maps, area_gt), policy, cfg)
        except (MapError, ValueError) as e:
            raise UsageError(f"link area {area_id}: {e}") from None
        status = result.update.status
        props = {lane.id: {"link_area": area_id, "status": status.get(lane.id, "unchanged")}
                 for lane in result.update.lanes}
        features += lanes_to_features(result.update.lanes, props)
        report["link_areas"][area_id] = result.to_json()
        m = result.metrics or {}
        print(f"link area {area_id}: {len(result.selected)}/{len(maps)} local maps selected, "
              f"{len(result.fused_lanes)} fused lanes, changes: "
              + (", ".join(f"{c.kind} {c.lane_id}" for c in result.update.changes) or "none")
              + (f", AME {m['ame']:.3f} m, coverage {m['coverage']:.2f}" if m.get("ame") is not None
                 and np.isfinite(m["ame"]) else ""))
    untouched = [lane for lane in prior if lane.id not in claimed]
    features += lanes_to_features(untouched, {lane.id: {"status": "not in a link area"} for lane in untouched})
    write_lane_map(args.out, features=features)
    report_path = args.report or args.out.with_suffix(".report.json")
    report_path.parent.mkdir(parents=True, exist_ok=True)
    report_path.write_text(json.dumps(report, indent=1))
    for note in report["notes"]:
        print(f"note: {note}")
    print(f"wrote {args.out} ({len(features)} lanes) and {report_path}")
    return 0
