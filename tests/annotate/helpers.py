"""Score rows and Label Studio exports for the annotate tests, in the formats the two sides write
(docs/scoring.md for score rows; Label Studio's documented JSON and JSON-MIN export forms)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from cleanmap_train.factors import FACTOR_SETS


def make_images(root: Path, names) -> list[str]:
    """Small PNGs under ``root``, one per name (a relative path)."""
    for i, name in enumerate(names):
        p = root / name
        p.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(np.full((8, 12, 3), 20 * i, np.uint8)).save(p)
    return list(names)


def peaked(value: int, mass: float) -> list[float]:
    """11 probabilities: ``mass`` on ``value``, the rest spread evenly."""
    rest = (1.0 - mass) / 10
    return [mass if i == value else rest for i in range(11)]


def score_row(image_id: str, factors: dict, *, mass: float = 0.9, c_l: float = 0.8, gcs: float = 5.0,
              dpcs: float = 4.0) -> dict:
    """A scored row as ``cleanmap score`` writes it (stored orientation)."""
    return {"id": image_id, "factors": dict(factors),
            "distributions": {k: peaked(v, mass) for k, v in factors.items()}, "c_l": c_l,
            "visibility": factors["visibility"], "gcs": gcs, "dpcs": dpcs}


def clear_day(blur=1, illumination=2, degradation=3, occlusion=0, visibility=8) -> dict:
    values = {"blur_day": blur, "illumination": illumination, "degradation": degradation,
              "occlusion": occlusion, "visibility": visibility}
    assert tuple(values) == FACTOR_SETS["clear_day"]
    return values


def write_jsonl(path: Path, rows) -> Path:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows), encoding="utf-8")
    return path


def result(answers: dict) -> list[dict]:
    """An annotation's ``result`` as Label Studio stores it, from ``{control: answer}``."""
    items = []
    for name, value in answers.items():
        if name == "lane_clarity":
            kind, val = "choices", {"choices": [value]}
        elif name == "description":
            kind, val = "textarea", {"text": [value]}
        else:
            kind, val = "number", {"number": value}
        items.append({"id": f"r-{name}", "from_name": name, "to_name": "image", "type": kind, "value": val,
                      "origin": "manual"})
    return items


def annotation(aid: int, rater, answers: dict, *, cancelled: bool = False, updated_at="2026-12-25T10:00:00Z") -> dict:
    return {"id": aid, "completed_by": rater, "result": [] if cancelled else result(answers),
            "was_cancelled": cancelled, "ground_truth": False, "created_at": updated_at,
            "updated_at": updated_at, "lead_time": 12.5, "prediction": {}, "result_count": 0, "task": None,
            "project": 1, "parent_prediction": None, "parent_annotation": None}


def full_task(tid: int, task: dict, annotations: list[dict]) -> dict:
    """A task of the full JSON export: the imported task's data and predictions, the annotations."""
    for a in annotations:
        a["task"] = tid
    return {"id": tid, "data": task["data"], "annotations": annotations, "drafts": [],
            "predictions": [p.get("id", 1) for p in task.get("predictions", [])], "project": 1,
            "created_at": "2026-12-25T09:00:00Z", "updated_at": "2026-12-25T10:00:00Z", "inner_id": tid,
            "total_annotations": len(annotations), "cancelled_annotations": sum(a["was_cancelled"] for a in annotations),
            "total_predictions": 1, "comment_count": 0, "unresolved_comment_count": 0, "last_comment_updated_at": None,
            "updated_by": None, "comment_authors": [], "file_upload": None}


def min_rows(full: list[dict]) -> list[dict]:
    """The JSON-MIN form of a full export, as Label Studio's converter writes it: one row per
    submitted annotation (cancelled ones left out), one bare row per task nobody rated."""
    rows = []
    for task in full:
        submitted = [a for a in task["annotations"] if not a["was_cancelled"]]
        if not task["annotations"]:
            rows.append({**task["data"], "id": task["id"], "annotator": None, "annotation_id": None,
                         "created_at": None, "updated_at": None, "lead_time": None})
        for a in submitted:
            row = {**task["data"], "id": task["id"]}
            for item in a["result"]:
                v = item["value"]
                row[item["from_name"]] = (v["choices"][0] if item["type"] == "choices" else
                                          v["text"][0] if item["type"] == "textarea" else [v])
            row.update({"annotator": a["completed_by"], "annotation_id": a["id"], "created_at": a["created_at"],
                        "updated_at": a["updated_at"], "lead_time": a["lead_time"]})
            rows.append(row)
    return rows
