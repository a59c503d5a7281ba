#!/usr/bin/env python3
"""HGVL's acceptance rule: calibrate it, and the trade-off of wrong poses against localised share.

Input: `plumb-run replay --method hgvl` reports (JSON) recorded with the rule switched off, so
every solved pose is published with its ground-truth error and the quality the rule looks at
(`frames[].details.quality`, see shared/hgvl/src/acceptance.rs):

    printf '[hgvl.acceptance]\\nenabled = false\\n' > off.toml
    plumb-run replay --bundle SITE.plumb --sequence QUERY --method hgvl --config off.toml --report R.json

Then:

    tools/hgvl_acceptance_curve.py rule  NAME=R.json ...   # the shipped rule (configs/runtime.toml) per data set
    tools/hgvl_acceptance_curve.py curve NAME=R.json ...   # wrong poses vs localised share, sweeping min_inliers
    tools/hgvl_acceptance_curve.py calibrate NAME=R.json ...  # grid search on calibration reports only
    tools/hgvl_acceptance_curve.py table NAME=R.json ...   # markdown: rule off / rule on per data set
    tools/hgvl_acceptance_curve.py settle NAME=R.json ...  # appearance.settle_margin swept (reports
        recorded with the rival test refusing nothing and the appearance check recording only:
        [hgvl.acceptance.rival] max_ratio = 1.0, max_keypoint_ratio = 1.0,
        [hgvl.acceptance.appearance] min_margin = -2.0; the rule's min_margin is applied here)

`rule` applies exactly `judge()` of shared/hgvl/src/acceptance.rs (same tests, same order) to
the recorded quality, then the weak-fix floor (`[hgvl.acceptance.weak]`) to the recorded
confidence, so its numbers are what a replay with the rule on reports; a replay with the rule
on is the check (shared/hgvl/README.md, "Acceptance"). The rival search's own
settings (iterations, apart_m, apart_deg) act when the quality is recorded (rivals are recorded
from 10 inliers up); `rival.min_inliers` and `rival.max_ratio` can be swept here.

`calibrate` searches a grid of thresholds for the rule that localises the most frames (within
10 deg / 1 m) while publishing no pose beyond a safety margin (default 5 deg / 0.5 m, half the
wrong-pose bounds) on the calibration reports. Never pass the reports you report on.
"""
import argparse
import itertools
import json
import math
import os
import sys
import tomllib

RECALL = [("0.5deg_0.02m", 0.5, 0.02), ("1.5deg_0.05m", 1.5, 0.05), ("3deg_0.1m", 3.0, 0.1), ("5deg_0.5m", 5.0, 0.5), ("10deg_1m", 10.0, 1.0)]
WRONG = (10.0, 1.0)
RUNTIME_TOML = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "configs", "runtime.toml")


def shipped_rule():
    with open(RUNTIME_TOML, "rb") as f:
        return tomllib.load(f)["hgvl"]["acceptance"]


def judge(q, r):
    """None when accepted, else the failed test's name (acceptance.rs `judge`, same order)."""
    if q["inliers"] < r["min_inliers"]:
        return "few_inliers"
    # A report without the distinct-keypoint count is judged on its inliers.
    if q.get("inlier_keypoints", q["inliers"]) < r.get("min_inlier_keypoints", 0):
        return "few_inlier_keypoints"
    if q["inlier_ratio"] < r["min_inlier_ratio"]:
        return "low_inlier_ratio"
    if q["covered_cells"] < r["min_covered_cells"]:
        return "bunched"
    # serde writes a NaN as null: such a covariance fails, as in Rust.
    shared = shared_error_factor(q, r.get("independent_keypoints", 0))
    if q["position_std_m"] is None or not q["position_std_m"] * shared <= r["max_position_std_m"]:
        return "loose_position"
    if q["rotation_std_deg"] is None or not q["rotation_std_deg"] * shared <= r["max_rotation_std_deg"]:
        return "loose_rotation"
    rival = q.get("rival")
    rr = r["rival"]
    prior = q.get("prior") or {}
    settled_by_prior = prior.get("winner_agrees") and prior.get("rival_agrees") is False
    seen, ra = q.get("appearance"), r.get("appearance", {})
    if (rival and rr["enabled"] and rivals(rival, q, rr) and not winner_leads(rival, rr) and not settled_by_prior
            and not settled_by_appearance(seen, ra)):
        return "ambiguous"
    if (rival and seen and ra.get("enabled", True) and seen.get("winner_ncc") is not None and seen.get("rival_ncc") is not None
            and seen["winner_ncc"] - seen["rival_ncc"] <= ra.get("min_margin", 0.0) and not settled_by_prior):
        return "looks_alike"
    return None


def settled_by_appearance(seen, ra):
    """acceptance.rs `FixQuality::settled_by_appearance`: the winner's render correlates with the
    frame by `settle_margin` more than the rival's (above 2: never)."""
    margin = ra.get("settle_margin", 3.0)
    return (bool(seen) and ra.get("enabled", True) and margin <= 2.0 and seen.get("winner_ncc") is not None
            and seen.get("rival_ncc") is not None and seen["winner_ncc"] - seen["rival_ncc"] >= margin)


def shared_error_factor(q, independent):
    """acceptance.rs `FixQuality::shared_error_factor`: sqrt(keypoints / independent), >= 1."""
    if not independent:
        return 1.0
    return max(1.0, q.get("inlier_keypoints", q["inliers"]) / independent) ** 0.5


def rivals(rival, q, rr):
    """acceptance.rs `Rival::rivals`: from min_inliers up, max_ratio of the winner's inliers
    (correspondences); or max_keypoint_ratio of its distinct query keypoints (reports without
    the keypoint counts: correspondences only)."""
    if rival["inliers"] >= rr["min_inliers"] and rival["inliers"] >= rr["max_ratio"] * q["inliers"]:
        return True
    if "winner_keypoints" not in rival:
        return False
    return rival["exclusive_inliers"] + rival["shared_keypoints"] >= rr.get("max_keypoint_ratio", 1.0) * rival["winner_keypoints"]


def winner_leads(rival, rr):
    """acceptance.rs `Rival::winner_leads` (False for reports recorded before the keypoint counts)."""
    if "winner_keypoints" not in rival:
        return False
    w = rival["winner_keypoints"]
    winner_only = max(w - rival["shared_keypoints"], 0)
    lead = rr.get("min_lead", 1.0)
    return rival["shared_keypoints"] >= rival["exclusive_inliers"] and rival["exclusive_inliers"] < rr["max_ratio"] * w and winner_only >= lead * w and lead < 1.0


def load(arg):
    name, _, path = arg.partition("=")
    if not path:
        name, path = os.path.basename(arg), arg
    with open(path) as f:
        rep = json.load(f)
    frames = []
    for fr in rep["frames"]:
        d = fr.get("details") or {}
        q = d.get("quality") if isinstance(d, dict) else None
        err = (fr["rot_err_deg"], fr["trans_err_m"]) if fr.get("rot_err_deg") is not None else None
        if fr.get("localized") and q is None:
            sys.exit(f"{path}: frame {fr['name']} was localised without a recorded quality (replay of an older plumb-run?)")
        frames.append({"name": fr["name"], "q": q if fr.get("localized") else None, "err": err, "confidence": fr.get("confidence")})
    return name, frames


def vouched_by_render(q, weak):
    """`[hgvl.acceptance.weak] vouch_ncc` / `vouch_lead` (acceptance.rs `vouched_by`) on the
    recorded renders: a rule-off replay renders every weak fix."""
    a = q.get("appearance") or {}
    w, rv = a.get("winner_ncc"), a.get("rival_ncc")
    ncc, lead = weak.get("vouch_ncc", 2.0), weak.get("vouch_lead", 0.0)
    return ncc <= 1.0 and w is not None and w >= ncc and (rv is None or w - rv >= lead)


def score(frames, r):
    """Localised share, wrong and near-wrong poses, recall and rejection reasons under rule r."""
    n = len(frames)
    out = {"queries": n, "published": 0, "wrong": 0, "near_wrong": 0, "reasons": {}, "recall": {k: 0 for k, _, _ in RECALL}}
    for f in frames:
        if f["q"] is None:
            continue
        why = judge(f["q"], r) if r["enabled"] else None
        # The weak-fix floor (localise.rs, after acceptance.rs `judge`): the frame's recorded
        # confidence, which a rule-off replay records for every solved pose.
        weak = r.get("weak", {})
        has_rival = f["q"].get("rival") is not None or not weak.get("only_with_rival", False)
        if not why and r["enabled"] and f["confidence"] is not None and f["q"]["inliers"] < weak.get("below_inliers", 0) \
                and has_rival and not f["confidence"] >= weak.get("min_confidence", 0.0) \
                and not vouched_by_render(f["q"], weak):
            why = "weak_unconfident"
        if why:
            out["reasons"][why] = out["reasons"].get(why, 0) + 1
            continue
        out["published"] += 1
        rot, trans = f["err"] if f["err"] else (math.inf, math.inf)
        if not (rot <= WRONG[0] and trans <= WRONG[1]):
            out["wrong"] += 1
        if not (rot <= r.get("_margin", WRONG)[0] and trans <= r.get("_margin", WRONG)[1]):
            out["near_wrong"] += 1
        for k, dr, dt in RECALL:
            out["recall"][k] += rot <= dr and trans <= dt
    out["recall"] = {k: 100.0 * v / max(n, 1) for k, v in out["recall"].items()}
    out["localised"] = out["recall"]["10deg_1m"]
    return out


def line(name, s):
    rec = " ".join(f"{s['recall'][k]:5.1f}" for k, _, _ in RECALL)
    reasons = ", ".join(f"{k} {v}" for k, v in sorted(s["reasons"].items())) or "-"
    return f"{name:<14} {s['queries']:>4} {s['published']:>5} {s['wrong']:>5}  {rec}   {reasons}"


HEADER = f"{'data set':<14} {'qs':>4} {'publ':>5} {'wrong':>5}  {'0.5/2':>5} {'1.5/5':>5} {'3/10':>5} {'5/50':>5} {'10/1m':>5}   not published (reason count)"


def cmd_rule(sets, r, _a):
    print("rule:", json.dumps({k: v for k, v in r.items() if not k.startswith("_")}))
    print(HEADER)
    for name, frames in sets:
        print(line(name, score(frames, r)))
        off = dict(r, enabled=False)
        print(line("  (rule off)", score(frames, off)))


def cmd_table(sets, r, _a):
    """The README's markdown table: per data set, rule off and the rule, wrong and recall."""
    cols = ["0.5deg_0.02m", "1.5deg_0.05m", "10deg_1m"]
    print("| data set | rule off: wrong | 0.5/2 | 1.5/5 | 10/1 | rule on: wrong | 0.5/2 | 1.5/5 | 10/1 |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, frames in sets:
        off, on = score(frames, dict(r, enabled=False)), score(frames, r)
        cells = [str(off["wrong"])] + [f"{off['recall'][c]:.1f}" for c in cols] + [str(on["wrong"])] + [f"{on['recall'][c]:.1f}" for c in cols]
        print(f"| {name} | " + " | ".join(cells) + " |")


def cmd_curve(sets, r, a):
    print("min_inliers sweep, the other tests as in the rule:", json.dumps({k: v for k, v in r.items() if not k.startswith("_")}))
    print(f"{'data set':<14} " + " ".join(f"{m:>10}" for m in a.sweep) + "   (wrong poses / localised % within 10 deg, 1 m)")
    for name, frames in sets:
        cells = []
        for m in a.sweep:
            s = score(frames, dict(r, min_inliers=m))
            cells.append(f"{s['wrong']:>3}/{s['localised']:5.1f}%")
        print(f"{name:<14} " + " ".join(f"{c:>10}" for c in cells))
    off = [score(frames, dict(r, enabled=False)) for _, frames in sets]
    print("rule off:", ", ".join(f"{n} {s['wrong']}/{s['localised']:.1f}%" for (n, _), s in zip(sets, off)))


def cmd_calibrate(sets, r, a):
    grid = {
        "min_inliers": [15, 20, 25, 30, 35, 40, 50, 60],
        "min_inlier_ratio": [0.0, 0.1, 0.15, 0.2],
        "min_covered_cells": [0, 3, 4, 5],
        "max_position_std_m": [1000.0, 0.05, 0.03, 0.02],
        "max_rotation_std_deg": [180.0, 0.5, 0.4, 0.3],
        "rival_min_inliers": [10, 15, 20],
        "rival_max_ratio": [1.0, 0.5, 0.35, 0.25],
        "rival_min_lead": [1.0, 0.5, 0.4, 0.3, 0.2],
    }
    margin = (a.margin_deg, a.margin_m)
    best = None
    for vals in itertools.product(*grid.values()):
        p = dict(zip(grid.keys(), vals))
        rule = dict(r, _margin=margin, min_inliers=p["min_inliers"], min_inlier_ratio=p["min_inlier_ratio"], min_covered_cells=p["min_covered_cells"],
                    max_position_std_m=p["max_position_std_m"], max_rotation_std_deg=p["max_rotation_std_deg"], rival=dict(r["rival"], min_inliers=p["rival_min_inliers"], max_ratio=p["rival_max_ratio"], min_lead=p["rival_min_lead"]))
        ss = [score(frames, rule) for _, frames in sets]
        if any(s["near_wrong"] for s in ss):
            continue
        loc = sum(s["localised"] for s in ss) / len(ss)
        # Ties: the stricter rule (more inliers, then a tighter ratio) keeps more margin.
        key = (round(loc, 6), p["min_inliers"], p["min_inlier_ratio"], p["min_covered_cells"], -p["max_position_std_m"], -p["max_rotation_std_deg"], -p["rival_min_inliers"], -p["rival_max_ratio"], p["rival_min_lead"])
        if best is None or key > best[0]:
            best = (key, p, ss)
    if best is None:
        sys.exit("no rule on the grid publishes no pose beyond the margin")
    _, p, ss = best
    print(f"best on the calibration reports (no pose beyond {margin[0]} deg / {margin[1]} m published):", json.dumps(p))
    print(HEADER)
    for (name, _), s in zip(sets, ss):
        print(line(name, s))


def cmd_settle(sets, r, a):
    """appearance.settle_margin swept: what the renders settle of the frames the rival test refuses."""
    print("| settle_margin | published | wrong | ambiguous (refused) | 0.5/2 | 1.5/5 | 10/1 |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for m in a.settle:
        rule = dict(r, appearance=dict(r.get("appearance", {}), settle_margin=m))
        scores = [score(frames, rule) for _, frames in sets]
        n = max(1, sum(x["queries"] for x in scores))
        rec = [sum(x["recall"][k] * x["queries"] for x in scores) / n for k in ("0.5deg_0.02m", "1.5deg_0.05m", "10deg_1m")]
        amb = sum(x["reasons"].get("ambiguous", 0) for x in scores)
        print(f"| {'never' if m > 2 else m} | {sum(x['published'] for x in scores)} | {sum(x['wrong'] for x in scores)} | {amb} | "
              + " | ".join(f"{v:.1f}" for v in rec) + " |")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("command", choices=["rule", "curve", "calibrate", "table", "settle"])
    ap.add_argument("reports", nargs="+", help="NAME=report.json (a replay with [hgvl.acceptance] enabled = false)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a rule value (rival.max_ratio=0.4, appearance.settle_margin=0.3, weak.vouch_ncc=2.0); default: configs/runtime.toml")
    ap.add_argument("--sweep", type=lambda s: [int(v) for v in s.split(",")], default=[15, 20, 25, 30, 40, 50, 60, 80, 100])
    ap.add_argument("--settle", type=lambda s: [float(v) for v in s.split(",")], default=[3.0, 0.5, 0.4, 0.3, 0.25, 0.2, 0.15, 0.1, 0.05],
                    help="settle: the appearance.settle_margin values to sweep (3: never)")
    ap.add_argument("--margin-deg", type=float, default=5.0)
    ap.add_argument("--margin-m", type=float, default=0.5)
    a = ap.parse_args()
    r = shipped_rule()
    r["enabled"] = True
    for kv in a.set:
        k, _, v = kv.partition("=")
        table, _, key = k.rpartition(".")
        # A sub-table's key (rival.max_ratio, appearance.settle_margin, weak.vouch_ncc) or the rule's own.
        target = r.get(table) if table else r
        if not isinstance(target, dict) or key not in target:
            sys.exit(f"--set {kv}: configs/runtime.toml's [hgvl.acceptance] has no key {k}")
        target[key] = float(v) if "." in v else int(v)
    sets = [load(x) for x in a.reports]
    {"rule": cmd_rule, "curve": cmd_curve, "calibrate": cmd_calibrate, "table": cmd_table, "settle": cmd_settle}[a.command](sets, r, a)


if __name__ == "__main__":
    main()
