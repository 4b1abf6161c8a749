# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 5. Confidence-driven map fusion on a real Lanelet2 map (docs/method.md, "Fusion policies" to "AME")
#
# The downstream half of CleanMAP: per link area, rank the crowdsourced local maps by confidence (mean of
# their images' scores), keep the best ones, align each to the prior map with ICP, fuse with DBSCAN,
# update the map (shift / delete / add) and measure the Average Mapping Error (AME) against ground truth.
#
# **Data:** real lane geometry from the Lanelet2 example map of Karlsruhe (fixtures/real_maps, BSD-3) cut
# into 50 m link areas; the priors are modified and the local maps are *simulated* from the true lanes
# (data_cards/crowdsourcing_simulator.md). Not the paper's Daxing data. The fusion module takes
# confidences as numbers; here they come from the simulator's idealised scorer, and `make demo` feeds it
# the trained model's scores instead (`cleanmap_train.fusion.ModelConfidence`).

# %% tags=["parameters"]
N_LINK_AREAS = 6
MAPS_PER_AREA = 5
IMAGES_PER_MAP = 10
SEED = 0
OUT = "runs/notebooks/05_fusion"

# %%
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from IPython.display import Image, Markdown, display

from cleanmap_train.demo.config import resolve_path
from cleanmap_train.fusion import (
    POLICIES,
    FusionConfig,
    SimulatedConfidence,
    fuse_link_area,
    parse_policy,
    read_lanelet2,
    reproduce,
    select_top_k_in_band,
)
from cleanmap_train.fusion.plots import plot_link_area
from cleanmap_train.fusion.reproduce import build_link_areas
from cleanmap_train.paper_reference import FUSION_AME_MEAN

MAP = resolve_path("fixtures/real_maps/lanelet2_karlsruhe/mapping_example.osm")
out = Path(OUT)
out.mkdir(parents=True, exist_ok=True)

# %% [markdown]
# ## The map

# %%
lmap = read_lanelet2(MAP, line_types=("line_thin", "line_thick", "road_border", "curbstone"))
print(f"{len(lmap.lanes)} lane lines from {lmap.n_ways} ways; way types: {lmap.way_types}")
plt.figure(figsize=(6, 6))
for lane in lmap.lanes:
    plt.plot(*lane.points.T, lw=0.6, color="k")
plt.gca().set_aspect("equal")
plt.title("Karlsruhe Lanelet2 example map (metres)");
assert lmap.lanes

# %% [markdown]
# ## Link areas, modified priors and simulated local maps
# `build_link_areas` tiles the map, keeps multi-lane straight-ish tiles, shifts / deletes / adds a lane in
# each prior, and simulates one local map per traversal. Each traversal has an image-quality level; its
# images' confidences come from a `ConfidenceSource` (here `SimulatedConfidence`: 10 x quality + noise).

# %%
built = build_link_areas(MAP, seed=SEED, n_link_areas=N_LINK_AREAS, maps_per_area=MAPS_PER_AREA,
                         images_per_map=IMAGES_PER_MAP)
area, sims = built[0]
print(f"{len(built)} link areas; first: {area.id}, {len(area.ground_truth)} true lanes, expected changes:",
      [c.kind for c in area.expected_changes])
print(pd.DataFrame({"local map": [m.id for m in area.local_maps],
                    "traversal quality": [round(s.traversal.quality, 2) for s in sims],
                    "confidence (mean of images)": [round(m.confidence, 2) for m in area.local_maps],
                    "points": [len(m.points) for m in area.local_maps]}))
assert len(built) <= N_LINK_AREAS and all(len(a.local_maps) == MAPS_PER_AREA for a, _ in built)

# %% [markdown]
# ## Selection: the paper's rule and the compared policies
# The paper's rule keeps the top-k maps within 10% of the best map's confidence. The compared policies:
# baseline (all), Seq1 / Seq3 / Seq5 (top k), and the MiniGPT row (only images with confidence >= 7).

# %%
conf = [m.confidence for m in area.local_maps]
print("band (top-k within [0.9 C_best, C_best]):", [area.local_maps[i].id for i in select_top_k_in_band(conf)])
for name in POLICIES:
    print(f"{name:>9s}: {parse_policy(name).describe()}")

# %% [markdown]
# ## One link area through ICP + DBSCAN under every policy

# %%
results = {name: fuse_link_area(area, parse_policy(name), FusionConfig()) for name in POLICIES}
table = pd.DataFrame({name: {"maps fused": len(r.selected), "AME (m)": (r.metrics or {}).get("ame"),
                             "coverage": (r.metrics or {}).get("coverage")} for name, r in results.items()}).T
display(table)
plot_link_area(area, results["seq3"], out / "link_area.png")
display(Image(filename=str(out / "link_area.png")))
assert all(r.metrics is not None for r in results.values())

# %% [markdown]
# ## The paper's AME table, reproduced on this map
# `reproduce` runs every link area and policy and writes `table.json`, `table.md` and the figures. The
# paper's numbers are printed beside ours, labelled as theirs.

# %%
tab = reproduce(MAP, out / "reproduce", seed=SEED, n_link_areas=N_LINK_AREAS, maps_per_area=MAPS_PER_AREA,
                images_per_map=IMAGES_PER_MAP, confidence_source=SimulatedConfidence(0.5))
mean = tab["mean"]["ame"]
display(pd.DataFrame({"ours (simulated local maps)": mean,
                      "paper (their data)": {p: FUSION_AME_MEAN.get(p) for p in mean}}))
display(Image(filename=str(out / "reproduce" / "ame.png")))
assert tab["n_link_areas"] == len(built) and all(v is None or v > 0 for v in mean.values())

# %% [markdown]
# ## What if the confidences were uninformative?
# A `ConfidenceSource` is any object with `image_confidences(traversal, rng)`. One that scores every
# image at random shows how much of the gain comes from the confidence ranking:


# %%
class RandomConfidence:
    """A scorer that knows nothing: uniform 0-10 per image."""

    def image_confidences(self, traversal, rng):
        return rng.uniform(0.0, 10.0, traversal.n_images)


rand = reproduce(MAP, out / "random", seed=SEED, n_link_areas=N_LINK_AREAS, maps_per_area=MAPS_PER_AREA,
                 images_per_map=IMAGES_PER_MAP, confidence_source=RandomConfidence(), plots=False)
display(pd.DataFrame({"simulated scorer": mean, "random scorer": rand["mean"]["ame"]}))
