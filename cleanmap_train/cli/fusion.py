"""``cleanmap fusion``: CleanMAP's fusion experiment (``reproduce``) and fusion of your own maps (``run``).

The paper's confidence-driven local map fusion and map update. Thin: parsing and printing only;
the work is in :mod:`cleanmap_train.fusion` (``run``: :func:`~cleanmap_train.fusion.map_fusion.fuse_map`
partitions the job into link areas and fuses them on the engine ``--engine`` names, serial or Ray).
A link area that fails is listed in the report with its error, the others are kept, and the
command exits with status 1.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np

from .. import atomic
from ..config import ConfigError, apply_overrides, from_dict, load_yaml


def _typed(cls, config_path, overrides):
    from . import UsageError

    try:
        data = load_yaml(config_path) if config_path else {}
        return from_dict(cls, apply_overrides(data, overrides or []), source=str(config_path or "--set"))
    except ConfigError as e:
        raise UsageError(str(e)) from None


def register(sub) -> None:
    p = sub.add_parser("fusion", help="confidence-driven local map fusion and map update",
                       description="Confidence-driven selection, ICP, DBSCAN fusion, map update and AME.")
    fsub = p.add_subparsers(dest="fusion_command", required=True, metavar="SUBCOMMAND")

    r = fsub.add_parser("reproduce", help="the paper's protocol on a Lanelet2 map with simulated local maps",
                        description="Find link areas in a Lanelet2 map, modify the priors, simulate local maps, "
                                    "run every selection policy for each seed and write table.json, table.md "
                                    "(means with 95%% bootstrap intervals over seeds x link areas), ame.png.")
    r.add_argument("--map", type=Path, required=True, help="Lanelet2 .osm file")
    r.add_argument("--out", type=Path, required=True, help="output directory")
    r.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    r.add_argument("--seeds", type=int, default=1, help="number of seeds: SEED .. SEED+SEEDS-1 (default 1)")
    r.add_argument("--link-areas", type=int, default=6, help="number of link areas (default 6, as the paper)")
    r.add_argument("--maps-per-area", type=int, default=5, help="local maps per link area (default 5)")
    r.add_argument("--images-per-map", type=int, default=10, help="images per local map (default 10)")
    r.add_argument("--tile-length", type=float, default=None,
                   help="link-area side in metres (default: 50, else 40 or 30 where the map has no 50 m link area)")
    _engine_flags(r)
    r.add_argument("--config", type=Path, help="YAML with ReproduceConfig keys")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    r.add_argument("--no-plots", action="store_true")
    r.add_argument("--overwrite", action="store_true", help="replace an --out directory that holds an earlier run")
    r.set_defaults(func=_holding_out(run_reproduce, _reproduce_outputs), kept_on_write_failure=_kept,
                   kept_on_interrupt=_kept_on_interrupt)

    u = fsub.add_parser("run", help="fuse your own local maps into a prior map",
                        description="Select local maps by confidence, align them to the prior, fuse, update; "
                                    "writes the updated map as GeoJSON (WGS84 lon/lat), as Lanelet2 OSM when the "
                                    "prior is one, and a JSON report.")
    u.add_argument("--prior", type=Path, required=True,
                   help="prior map: Lanelet2 .osm, or GeoJSON (WGS84 lon/lat, or local metres with a frame member)")
    u.add_argument("--local-maps", type=Path, required=True, help="local maps GeoJSON (lon/lat or local metres)")
    u.add_argument("--policy", default="seq3",
                   help="baseline, seq1, seq3, seq5, band, threshold, map_threshold, seq3_sequential, or "
                        "k=..,band=..,threshold=..,map_threshold=..,sequential")
    u.add_argument("--out", type=Path, required=True, help="updated map, GeoJSON")
    u.add_argument("--out-osm", type=Path,
                   help="updated map, Lanelet2 OSM (default with a Lanelet2 prior: OUT with .osm)")
    u.add_argument("--local-metres", action="store_true",
                   help="write the GeoJSON in local metres (with its origin) instead of WGS84 lon/lat")
    u.add_argument("--report", type=Path, help="JSON report (default: OUT with .report.json)")
    u.add_argument("--ground-truth", type=Path, help="ground-truth lanes (GeoJSON) for AME and coverage")
    u.add_argument("--origin", help="LAT,LON of the metric frame (default: the prior's own origin)")
    u.add_argument("--line-types", default="line_thin,line_thick",
                   help="way types read from a Lanelet2 prior, comma-separated (add road_border,curbstone "
                        "for road edges)")
    u.add_argument("--margin", type=float, default=20.0,
                   help="prior lanes within this many metres of a link area's points take part (default 20)")
    _engine_flags(u)
    u.add_argument("--config", type=Path, help="YAML with FusionConfig keys")
    u.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    u.add_argument("--overwrite", action="store_true",
                   help="replace the outputs of an earlier run (--out, the OSM and the report: all are deleted first)")
    u.set_defaults(func=_holding_out(run_fusion, _run_outputs, files=True), kept_on_write_failure=_kept,
                   kept_on_interrupt=_kept_on_interrupt)


def _kept(args, room: bool = True) -> str:
    """What a run that could not write (or, without ``room``, was interrupted) left: the outputs
    written before (never beside an earlier run's, which ``--overwrite`` deleted first) and that it
    did not finish."""
    make_room = "make room and " if room else ""
    if args.fusion_command == "reproduce":
        return f"the run did not finish ({args.out} holds part of it); {make_room}rerun with --overwrite"
    written = [o.path.name for o in _run_outputs(args) if o.path.exists()]
    if not written:
        return f"the run did not finish; {make_room}run it again"
    return f"kept {', '.join(written)} and no report: the run did not finish; {make_room}rerun with --overwrite"


def _kept_on_interrupt(args) -> str:
    return _kept(args, room=False)


def _engine_flags(p) -> None:
    p.add_argument("--engine", choices=("serial", "ray"), default="serial",
                   help="where link areas are fused: serial (this process, the default) or ray (Ray tasks; "
                        "needs the cleanmap_train[ray] extra)")
    p.add_argument("--ray-address", metavar="ADDR",
                   help="Ray cluster to run on: auto (the cluster this node joined with ray start), HOST:6379 "
                        "or ray://HOST:10001 (default: a new local Ray)")
    p.add_argument("--num-cpus", type=int, help="CPUs of the local Ray (default: all of this machine's)")


def _engine(args) -> dict:
    """``engine`` / ``address`` / ``num_cpus`` for :func:`cleanmap_train.fusion.engine.run_areas`."""
    from . import UsageError

    if args.engine == "serial" and (args.ray_address is not None or args.num_cpus is not None):
        raise UsageError("--ray-address and --num-cpus need --engine ray")
    if args.ray_address is not None and args.num_cpus is not None:
        raise UsageError("--num-cpus sets a local Ray's CPUs; a cluster at --ray-address has its own")
    if args.num_cpus is not None and args.num_cpus < 1:
        raise UsageError(f"--num-cpus must be >= 1, got {args.num_cpus}")
    return {"engine": args.engine, "address": args.ray_address, "num_cpus": args.num_cpus}


def _failed(failures: list[dict], n_areas: int, where) -> int:
    """Exit status 1 when a link area failed (each named on stderr), else 0."""
    import sys

    if not failures:
        return 0
    print(f"cleanmap fusion: {len(failures)} of {n_areas} link area(s) failed (errors in {where}):", file=sys.stderr)
    for f in failures[:20]:
        seed = f" (seed {f['seed']})" if "seed" in f else ""
        print(f"  link area {f['link_area']}{seed}: {f['error']}", file=sys.stderr)
    if len(failures) > 20:
        print(f"  ... and {len(failures) - 20} more", file=sys.stderr)
    return 1


def _holding_out(command, outputs, *, files: bool = False):
    """``command(args)`` holding the lock of ``args.out`` (:mod:`cleanmap_train.locks`): a second
    writer of the same output stops at once, naming the holder. Every output the command writes
    (``outputs(args)``) is checked first (:func:`cleanmap_train.locks.claim_outputs`): one that is
    an input, or holds one, is refused, and so is one that holds an earlier result unless
    ``--overwrite``, which deletes all of them before the run starts; with ``files``, each names a
    file (a folder is refused)."""
    def run(args) -> int:
        from ..locks import OutputLock, OutputRefused, claim_outputs
        from . import UsageError

        try:
            lock = OutputLock(args.out).acquire()
        except OutputRefused as e:
            raise UsageError(str(e)) from None
        try:
            try:
                claim_outputs(outputs(args), _inputs(args), overwrite=args.overwrite, files=files)
            except OutputRefused as e:
                raise UsageError(str(e)) from None
            return command(args)
        finally:
            lock.release()
    return run


def _inputs(args) -> list[tuple[str, Path | None]]:
    """``(flag, path)`` of every file a fusion command reads."""
    flags = ("--map", "--prior", "--local-maps", "--ground-truth", "--config")
    return [(flag, getattr(args, flag[2:].replace("-", "_"), None)) for flag in flags]


def _reproduce_outputs(args):
    """``fusion reproduce`` writes into one folder, ``--out``."""
    from ..locks import Output

    return [Output("--out", args.out)]


def _run_outputs(args):
    """Every file ``fusion run`` writes: the GeoJSON, the Lanelet2 OSM (a Lanelet2 prior only) and
    the report, the last two at their defaults beside ``--out`` where not given."""
    from ..locks import Output
    from . import UsageError

    lanelet2 = args.prior.suffix.lower() == ".osm"
    if args.out_osm and not lanelet2:
        raise UsageError("--out-osm needs a Lanelet2 .osm prior")
    outs = [Output("--out", args.out)]
    if lanelet2:
        outs.append(Output("--out-osm", args.out_osm) if args.out_osm
                    else Output("--out-osm", args.out.with_suffix(".osm"), "--out with .osm"))
    outs.append(Output("--report", args.report) if args.report
                else Output("--report", args.out.with_suffix(".report.json"), "--out with .report.json"))
    return outs


def run_reproduce(args) -> int:
    from ..fusion import MapError, ReproduceConfig, reproduce
    from ..ray_cluster import EngineError
    from . import UsageError

    overrides = list(args.set)
    if args.tile_length is not None:
        overrides.append(f"tile_length={args.tile_length}")
    cfg = _typed(ReproduceConfig, args.config, overrides)
    for name, value in (("--link-areas", args.link_areas), ("--maps-per-area", args.maps_per_area),
                        ("--images-per-map", args.images_per_map)):
        if value < 1:
            raise UsageError(f"{name} must be >= 1, got {value}")
    if args.seeds < 1:
        raise UsageError(f"--seeds must be >= 1, got {args.seeds}")
    engine = _engine(args)
    try:
        table = reproduce(args.map, args.out, seed=args.seed, seeds=args.seeds, n_link_areas=args.link_areas,
                          maps_per_area=args.maps_per_area, images_per_map=args.images_per_map,
                          config=cfg, plots=not args.no_plots, **engine)
    except (MapError, ValueError, EngineError) as e:
        raise UsageError(str(e)) from None
    from ..fusion.statistics import format_interval

    print(table["data"])
    print(f"{len(table['seeds'])} seed(s) x {table['n_link_areas']} link areas; mean [95% bootstrap interval]:")
    for p in table["policies"]:
        x = table["summary"][p]
        print(f"  {p:<16s} AME {format_interval(x['ame'])} m  coverage {format_interval(x['coverage'], 2)}  "
              f"F1 {format_interval(x['f1'], 2)}")
    print("paper (their data) mean AME: " + "  ".join(f"{p}={v:.2f}" for p, v in table["paper"]["mean"].items()))
    print(f"wrote {args.out}/table.json, table.md" + ("" if args.no_plots else ", ame.png, link_area.png"))
    return _failed(table["failures"], len(table["seeds"]) * table["n_link_areas"], f"{args.out}/table.json")


def _origin(args):
    from ..fusion.geo import parse_origin
    from . import UsageError

    if not args.origin:
        return None
    try:
        return parse_origin(args.origin)
    except ValueError as e:
        raise UsageError(f"--origin: {e}") from None


def _read_prior(args):
    """``(lanes, lane -> link area, frame, Lanelet2Map or None)``."""
    from ..fusion import MapError, read_lane_map, read_lanelet2
    from ..fusion.geo import GeoFrame

    origin = _origin(args)
    if args.prior.suffix.lower() == ".osm":
        types = tuple(t.strip() for t in args.line_types.split(",") if t.strip())
        if not types:
            raise MapError(f"--line-types {args.line_types!r} names no way type (e.g. line_thin,line_thick)")
        lmap = read_lanelet2(args.prior, origin=origin, line_types=types)
        return lmap.lanes, {}, lmap.frame, lmap
    f = read_lane_map(args.prior, GeoFrame(*origin) if origin else None)
    return f.lanes, f.link_areas, f.frame, None


def run_fusion(args) -> int:
    from ..fusion import FusionConfig, MapError, fuse_map, parse_policy, read_lane_map, read_local_maps
    from ..fusion.io_geojson import lanes_to_features, write_lane_map
    from ..fusion.lanelet2_update import write_lanelet2
    from ..ray_cluster import EngineError
    from . import UsageError

    cfg = _typed(FusionConfig, args.config, args.set)
    engine = _engine(args)
    try:
        policy = parse_policy(args.policy)
        prior, prior_area, frame, lmap = _read_prior(args)
        local = read_local_maps(args.local_maps, frame).local_maps
        gt = read_lane_map(args.ground_truth, frame).lanes if args.ground_truth else None
    except (MapError, ValueError) as e:
        raise UsageError(str(e)) from None
    try:
        fused = fuse_map(prior, local, policy, cfg, prior_area=prior_area, ground_truth=gt, margin=args.margin,
                         **engine)
    except (EngineError, ValueError) as e:
        raise UsageError(str(e)) from None
    n_maps = Counter(m.link_area for m in local)
    for area_id, result in fused.results.items():
        m = result.metrics or {}
        print(f"link area {area_id}: {len(result.selected)}/{n_maps[area_id]} local maps selected, "
              f"{len(result.fused_lanes)} fused lanes, changes: "
              + (", ".join(f"{c.kind} {c.lane_id}" for c in result.update.changes) or "none")
              + (f", AME {m['ame']:.3f} m, coverage {m['coverage']:.2f}" if m.get("ame") is not None
                 and np.isfinite(m["ame"]) else ""))
    geo = {"frame": frame, "local_metres": args.local_metres}
    features = lanes_to_features(fused.lanes, fused.properties, **geo)
    dropped = lmap.dropped if lmap is not None else []
    report = {"prior": str(args.prior), "prior_name": lmap.name if lmap else args.prior.name,
              "frame": frame.to_json() if frame else None, "policy": policy.name, "rule": policy.describe(),
              "engine": {k: v for k, v in engine.items() if v is not None},
              "n_link_areas": fused.n_link_areas, "n_failed": fused.n_failed, "failures": fused.failures,
              "link_areas": {a: r.to_json() for a, r in fused.results.items()},
              "prior_dropped": dropped, "prior_load_errors": lmap.load_errors if lmap is not None else [],
              "notes": dropped + list(fused.notes)}
    written = []
    outputs = {o.flag: o.path for o in _run_outputs(args)}
    # each file atomically, the report last, the earlier run's outputs all deleted before the run
    # (_holding_out): a killed run leaves no cut-short file, and an updated map without its report
    # (and the run's lock, OUT.lock) says the run did not finish
    if lmap is not None:
        osm = outputs["--out-osm"]
        try:
            w = write_lanelet2(osm, lmap, fused.changes)
        except MapError as e:
            raise UsageError(str(e)) from None
        report["lanelet2"] = w.to_json()
        report["notes"] += w.notes
        written.append(f"{osm} (Lanelet2: {len(w.shifted_ways)} ways shifted, {len(w.deleted_ways)} made virtual, "
                       f"{len(w.added_ways)} added" + (f", {len(w.left_out)} broken elements of the prior left out"
                                                       if w.left_out else "") + ")")
    write_lane_map(args.out, features=features, **geo)
    written.insert(0, f"{args.out} ({len(features)} lanes, "
                   + ("local metres" if args.local_metres or frame is None else "WGS84 lon/lat") + ")")
    report_path = outputs["--report"]
    atomic.write_text(report_path, json.dumps(report, indent=1))
    for note in report["notes"]:
        print(f"note: {note}")
    print("wrote " + ", ".join(written) + f" and {report_path}")
    return _failed(fused.failures, fused.n_link_areas, report_path)
