"""The demo README's sections on real data: the held-out real photos and their degraded copies with
the measured checks, and the CULane and ACDC frames (docs/results.md says what each check is)."""

from __future__ import annotations

from .readme_format import at_least, met, num, pct
from .real_photos import MEASURE_NAMES, MODERATE


def _order_cell(cell: dict | None, key: str) -> str:
    if cell is None:
        return "-"
    c = cell[key]
    return f"{pct(c['share_ordered'])} ({c['tied']} tied / {c['n_pairs']})"


def _ordering_table(r: dict) -> list[str]:
    """Severity x {all pairs, same photo} share ordered, for each measure the report has."""
    order = r["ordering"]
    cols = [(m, k) for m in order for k in ("all_pairs", "same_photo")]
    head = " | ".join(f"{'S_L' if m == 's_l' else 'E[S]'}, {'all pairs' if k == 'all_pairs' else 'same photo'}"
                      for m, k in cols)
    lines = [f"| severity | {head} |", "|---|" + "---|" * len(cols)]
    sevs = list(next(iter(order.values()))["by_severity"]) if order else []
    for sev in sevs:
        lines.append(f"| {sev} | " + " | ".join(_order_cell(order[m]["by_severity"].get(sev), k) for m, k in cols)
                     + " |")
    lines.append(f"| moderate ({MODERATE[0]}-{MODERATE[1]}) | "
                 + " | ".join(_order_cell(order[m]["moderate"], k) for m, k in cols) + " |")
    lines.append("| all | " + " | ".join(f"**{_order_cell(order[m]['overall'], k)}**" for m, k in cols) + " |")
    return lines


def _order_target_line(r: dict, m: str) -> str:
    o, ok_by, goal = r["ordering"][m], r["target_met"][m], pct(r["target"])
    parts = []
    for name, cell, ok in (("moderate severities", o["moderate"], ok_by["moderate"]),
                           ("all severities", o["overall"], ok_by["overall"])):
        if cell is None:
            parts.append(f"{name}: no copy")
            continue
        a = cell["all_pairs"]
        parts.append(f"{name} {a['ordered']} of {a['n_pairs']} pairs ordered ({pct(a['share_ordered'])}; "
                     f"{a['tied']} tied, {a['reversed']} reversed) against the {goal} target: {met(ok)}")
    return f"- {MEASURE_NAMES.get(m, m)}: " + "; ".join(parts) + "."


def real_section(r: dict, trained_on_real: bool) -> list[str]:
    seen = ("synthetic images and degraded copies of the *training* side of the same split" if trained_on_real
            else "synthetic images only")
    lines = ["## 5. Real photos (held-out side of the fixed split)", "",
             f"**Data:** {r['data']}. The scorer trained on {seen}; none of these photos.", "",
             "| folder (photos as they are) | n | mean S_L | mean DPCS |", "|---|---|---|---|"]
    lines += [f"| {g} | {v['n']} | {num(v['mean_visibility'], 2)} | {num(v['mean_dpcs'], 2)} |"
              for g, v in r["folders"].items()]
    lines += ["", "A clear photo should score above a degraded one (a check of ours, not the paper's). Share of "
              "(clear, degraded) pairs where the clear photo's value is strictly higher, for S_L (the scorer's "
              "visibility term, docs/method.md \"Lane clarity C_L and S_L\") and for E[S] of the visibility prompt; "
              "*all pairs* compares every clear photo with every degraded copy, *same photo* each copy with the "
              f"photo it was made from; a tie is not ordered. Severities {r['severities']}:", "",
              *_ordering_table(r), ""]
    lines += [_order_target_line(r, m) for m in r["ordering"]]
    if "measured" in r:
        lines += _measured_lines(r["measured"])
    lines += ["", "Report: [real_photos/report.md](real_photos/report.md) (per degradation); scores: "
              "`scores/real.jsonl`, `scores/real_degraded.jsonl`.", "",
              "![held-out real photos with their scores](real_photos/photos.png)", "",
              "![degraded copies](real_photos/examples.png)", ""]
    return lines


def _measured_lines(m: dict) -> list[str]:
    """The measured checks of the real-photo stage (``real_photos/report.md``, docs/results.md)."""
    from .real_checks import KEPT_TARGET, PAIR_TARGETS, REMOVED_TARGET

    names = {"s_l": "S_L", "expected_visibility": "E[S]"}
    lines = ["", f"Measured reference: {m['n_labelled']} images (photos with a paint mask and their copies) labelled "
             "with the visibility measured at the photo's paint mask, as the generator labels its images"
             + (f" (at the scorer's {m['input_size']} px input)" if m.get("input_size") else "")
             + "; a pair counts where two measured visibilities differ by 2 or more.", "",
             "| measure | measured pairs ordered | SRCC with the measured visibility | contrast-keeping edits: within 1 "
             "| paint removed: lower |", "|---|---|---|---|---|"]
    for k, v in m["pairs"].items():
        cf = m["counterfactual"].get(k, {})
        goal = PAIR_TARGETS.get(k)
        lines.append(f"| {names.get(k, k)} | {pct(v['share_ordered'])} of {v['n_pairs']} (target {pct(goal)}: "
                     f"{met(at_least(v['share_ordered'], goal))}) | {num(m['srcc'].get(k), 2)} | "
                     f"{pct(cf.get('contrast_kept'))} | {pct(cf.get('paint_removed'))} |")
    peers = {k: v for k, v in m["srcc"].items() if k not in m["pairs"]}
    lines += ["", "Generic peers against the measured visibility, SRCC: "
              + ", ".join(f"{k} {num(v, 2)}" for k, v in peers.items())
              + f". Targets: S_L within 1 under the contrast-keeping edits in {pct(KEPT_TARGET)} of photos, lower "
              f"with the paint removed in {pct(REMOVED_TARGET)}."]
    lines += [f"- {t}" for t in m.get("severity_notes", [])]
    return lines


def culane_section(c: dict) -> list[str]:
    h = c["lane_questions"]["headline"]
    auroc = ", ".join(f"{k} {num(v)}" for k, v in c["day_night"].items())
    return ["## Real CULane frames of held-out clips", "",
            f"{c['n_heldout']} real CULane frames (one day clip and the night clip, never in training; the "
            "recorder's clock cropped off; `fixtures/real_images/culane_clips/`), their lanes from CULane's own "
            f"`.lines.txt`. Line count answered right in {pct(h['accuracy'])} of frames, against "
            f"{pct(h['majority_accuracy'])} for always giving the most common count "
            f"({met(h['accuracy'] > h['majority_accuracy'])}). Day against night, AUROC: {auroc} (the night clip "
            "was filmed from another mount, so part of the difference is the camera). Reports: "
            "[culane/lane_questions/lane_questions.md](culane/lane_questions/lane_questions.md), "
            "[culane/day_night/categorical.md](culane/day_night/categorical.md).", "", *_adverse_lines(c)]


def _adverse_lines(c: dict) -> list[str]:
    """The ACDC condition frames against the CULane day frames, and the CULane counterfactuals."""
    lines = []
    if c.get("adverse"):
        conds = [k for k in next(iter(c["adverse"].values())) if k != "adverse"]
        lines += ["Real adverse conditions no one here drew: the ACDC frames (`fixtures/real_images/acdc_conditions/`) "
                  "against the held-out CULane day frames, AUROC (higher = the day frames score clearer; "
                  "[culane/conditions/categorical.md](culane/conditions/categorical.md)):", "",
                  "| score | all ACDC frames | " + " | ".join(conds) + " |", "|---|---|" + "---|" * len(conds)]
        lines += [f"| {s} | {num(v['adverse'])} | " + " | ".join(num(v.get(k)) for k in conds) + " |"
                  for s, v in c["adverse"].items()]
        lines.append("")
    if c.get("counterfactual"):
        cf = c["counterfactual"]
        lines += ["Counterfactual edits of the held-out CULane frames "
                  "([culane/counterfactual/counterfactual.md](culane/counterfactual/counterfactual.md)): "
                  + "; ".join(f"{k}: within 1 under contrast-keeping edits {pct(v['contrast_kept'])}, lower with "
                              f"the paint removed {pct(v['paint_removed'])}" for k, v in cf.items()) + ".", ""]
    return lines
