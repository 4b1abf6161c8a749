"""Map fusion and update (SPEC section 8): the downstream half of CleanMAP, model-free.

Given a link area's crowdsourced local maps and their per-image confidences: select maps by
confidence (:mod:`.selection`), align them to the prior with ICP (:mod:`.icp`), fuse them with
DBSCAN (:mod:`.dbscan_fusion`), apply shift / delete / add to the prior (:mod:`.changes`) and
measure the Average Mapping Error (:mod:`.ame`). :mod:`.pipeline` chains the steps for one link
area; :mod:`.reproduce` runs the paper's protocol on real Lanelet2 geometry with simulated local
maps (:mod:`.simulator`). Nothing here imports a model: confidences come in as numbers, or from
a :class:`~.simulator.ConfidenceSource`.
"""

from .ame import average_mapping_error, lateral_errors, mapping_metrics
from .changes import ChangeConfig, UpdateConfig, UpdateResult, change_scores, modify_prior, update_map
from .dbscan_fusion import DBSCANFusionConfig, FusionOutput, fuse_points
from .icp import ICPConfig, ICPResult, icp, lane_target
from .io_geojson import read_lane_map, read_local_maps, write_lane_map
from .io_lanelet2 import LANE_MARKING_TYPES, ROAD_EDGE_TYPES, read_lanelet2
from .maps import LaneLine, LinkArea, LocalMap, MapChange, MapError
from .pipeline import FusionConfig, LinkAreaResult, fuse_link_area
from .reproduce import ReproduceConfig, reproduce
from .selection import (
                        POLICIES,
                        SelectionPolicy,
                        filter_images,
                        parse_policy,
                        select_all,
                        select_in_band,
                        select_top_k,
                        select_top_k_in_band,
)
from .simulator import ConfidenceSource, SimulatedConfidence, SimulatorConfig, Traversal, simulate_local_maps
from .tiling import Tile, pick_link_areas, tile_lanes

__all__ = [
    "ChangeConfig", "ConfidenceSource", "DBSCANFusionConfig", "FusionConfig", "FusionOutput", "ICPConfig",
    "ICPResult", "LANE_MARKING_TYPES", "LaneLine", "LinkArea", "LinkAreaResult", "LocalMap", "MapChange",
    "MapError", "POLICIES", "ROAD_EDGE_TYPES", "ReproduceConfig", "SelectionPolicy", "SimulatedConfidence",
    "SimulatorConfig", "Tile", "Traversal", "UpdateConfig", "UpdateResult", "average_mapping_error",
    "change_scores", "filter_images", "fuse_link_area", "fuse_points", "icp", "lane_target", "lateral_errors",
    "mapping_metrics", "modify_prior", "parse_policy", "pick_link_areas", "read_lane_map", "read_lanelet2",
    "read_local_maps", "reproduce", "select_all", "select_in_band", "select_top_k", "select_top_k_in_band",
    "simulate_local_maps", "tile_lanes", "update_map", "write_lane_map",
]
