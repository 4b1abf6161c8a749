"""Map fusion and update: the downstream half of CleanMAP (confidence-driven local map fusion), model-free.

Given a link area's crowdsourced local maps and their per-image confidences: select maps by
confidence (:mod:`.selection`), align them to the prior with ICP (:mod:`.icp`), fuse them with
DBSCAN (:mod:`.dbscan_fusion`), one-shot or one after another (:mod:`.pipeline`), apply shift /
delete / add to the prior (:mod:`.changes`) and measure the Average Mapping Error (:mod:`.ame`).
Maps come in and go out as Lanelet2 OSM (:mod:`.io_lanelet2`, :mod:`.lanelet2_update`, through the
official ``lanelet2`` package) and as RFC 7946 GeoJSON (:mod:`.io_geojson`); :mod:`.geo` ties the
metric frame to latitude/longitude. :mod:`.reproduce` runs the paper's experiment on any real
Lanelet2 map (link areas from :mod:`.tiling`) with simulated local maps (:mod:`.simulator`), over
seeds, with bootstrap intervals (:mod:`.statistics`). :func:`~.map_fusion.fuse_map` fuses a whole
map: its link areas (:mod:`.partition`) each on an engine (:mod:`.engine`: this process, or Ray
tasks on a local Ray or a cluster), a failed area recorded and the others kept. Nothing here imports a model: confidences
come in as numbers, or from a :class:`~.simulator.ConfidenceSource`, such as
:class:`~.model_confidence.ModelConfidence`, which scores rendered images with a scorer it is given.
"""

from ..ray_cluster import ENGINES, EngineError
from .ame import average_mapping_error, lateral_errors, mapping_metrics
from .changes import ChangeConfig, UpdateConfig, UpdateResult, change_scores, modify_prior, update_map
from .dbscan_fusion import DBSCANFusionConfig, FusionOutput, fuse_points
from .engine import AreaOutcome, run_areas
from .geo import GeoFrame
from .icp import ICPConfig, ICPResult, icp, lane_target
from .io_geojson import read_lane_map, read_local_maps, write_lane_map, write_local_maps
from .io_lanelet2 import LANE_MARKING_TYPES, ROAD_EDGE_TYPES, Lanelet2Map, read_lanelet2
from .lanelet2_update import write_lanelet2
from .map_fusion import MapFusion, fuse_map
from .maps import LaneLine, LinkArea, LocalMap, MapChange, MapError
from .model_confidence import ModelConfidence, ReplayConfidence, TraversalRecord, scorer_agreement
from .partition import Partition, partition_link_areas
from .pipeline import FusionConfig, LinkAreaResult, fuse_link_area
from .reproduce import ReproduceConfig, reproduce
from .selection import (
                        POLICIES,
                        SelectionPolicy,
                        filter_images,
                        parse_policy,
                        select_above,
                        select_all,
                        select_in_band,
                        select_top_k,
                        select_top_k_in_band,
)
from .simulator import ConfidenceSource, SimulatedConfidence, SimulatorConfig, Traversal, simulate_local_maps
from .tiling import LinkAreaRule, Tile, find_link_areas, pick_link_areas, tile_lanes

__all__ = [
    "ENGINES", "AreaOutcome", "EngineError", "MapFusion", "Partition", "fuse_map", "partition_link_areas",
    "run_areas",
    "ChangeConfig", "ConfidenceSource", "DBSCANFusionConfig", "FusionConfig", "FusionOutput", "GeoFrame",
    "ICPConfig", "ICPResult", "LANE_MARKING_TYPES", "LaneLine", "Lanelet2Map", "LinkArea", "LinkAreaResult",
    "LinkAreaRule", "LocalMap", "MapChange", "MapError", "ModelConfidence", "POLICIES", "ROAD_EDGE_TYPES", "ReplayConfidence",
    "ReproduceConfig", "SelectionPolicy", "SimulatedConfidence", "SimulatorConfig", "Tile", "Traversal",
    "TraversalRecord", "UpdateConfig", "UpdateResult",
    "average_mapping_error", "change_scores", "filter_images", "find_link_areas", "fuse_link_area", "fuse_points",
    "icp", "lane_target", "lateral_errors", "mapping_metrics", "modify_prior", "parse_policy", "pick_link_areas",
    "read_lane_map", "read_lanelet2", "read_local_maps", "reproduce", "scorer_agreement", "select_above", "select_all",
    "select_in_band", "select_top_k", "select_top_k_in_band", "simulate_local_maps", "tile_lanes", "update_map",
    "write_lane_map", "write_lanelet2", "write_local_maps",
]
