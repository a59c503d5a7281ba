#!/usr/bin/env python3
"""Where HGVL fails: each query's distance to the nearest keyframe, by outcome.

For a replay report of a dataset whose mapping/ and query/ runs have ground-truth poses
(`plumb-build synth` halls), groups the queries by outcome (ok, weak fix, ambiguous, too few
RANSAC inliers, another acceptance test) and prints, per group, how many have a keyframe
within 1 m / 20 deg, how many had such a keyframe among the LightGlue candidates, the median
distance (m / deg) to the nearest keyframe, and the wrong poses published (> 10 deg or > 1 m):

    plumb-run replay --bundle B --sequence H/query --method hgvl --report R.json
    tools/hgvl_failure_distance.py --dataset H R.json

The nearest keyframe is the one minimising metres + degrees / 20. Standard library only.
"""
import argparse
import glob
import json
import math
import os
import statistics
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from work_poses_eval import read_pose  # noqa: E402  (the same pose.txt reading)


def outcome(failure):
    if failure is None:
        return "ok"
    if "weak fix" in failure:
        return "weak"
    if "ambiguous" in failure:
        return "ambiguous"
    if failure.startswith("best pose has") or "correspondences" in failure:
        return "ransac"
    return "acceptance"


def apart(a, b):
    (ra, ta), (rb, tb) = a, b
    metres = math.dist(ta, tb)
    trace = sum(ra[i][k] * rb[i][k] for i in range(3) for k in range(3))  # trace(Ra^T Rb)
    return metres, math.degrees(math.acos(max(-1.0, min(1.0, (trace - 1) / 2))))


def close(d):
    return d[0] < 1.0 and d[1] < 20.0


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", required=True, help="folder with mapping/ and query/ (ground-truth poses)")
    ap.add_argument("report", help="plumb-run replay --method hgvl report")
    a = ap.parse_args()
    keyframes = {}
    for path in sorted(glob.glob(os.path.join(a.dataset, "mapping", "frame-*.pose.txt"))):
        keyframes[os.path.basename(path)[: -len(".pose.txt")]] = read_pose(path)
    report = json.load(open(a.report))
    groups = {}
    for fr in report["frames"]:
        truth = read_pose(os.path.join(a.dataset, "query", fr["name"] + ".pose.txt"))
        near = min((apart(truth, k) for k in keyframes.values()), key=lambda d: d[0] + d[1] / 20)
        lightglue = [c["name"] for c in (fr.get("details") or {}).get("candidates", []) if c["lightglue_layers"] is not None and c["name"] in keyframes]
        wrong = fr["localized"] and fr["rot_err_deg"] is not None and (fr["rot_err_deg"] > 10 or fr["trans_err_m"] > 1)
        groups.setdefault(outcome(fr["failure"]), []).append((near, any(close(apart(truth, keyframes[n])) for n in lightglue), wrong))
    print(f"{a.report}: {report['localized']} of {report['queries']} localised, {report['wrong_poses']} wrong")
    for name, rows in sorted(groups.items(), key=lambda g: -len(g[1])):
        print(
            f"  {name:10s} {len(rows):4d} queries: keyframe within 1 m / 20 deg {sum(close(r[0]) for r in rows):4d}, among LightGlue's candidates {sum(r[1] for r in rows):4d}; "
            f"nearest keyframe median {statistics.median(r[0][0] for r in rows):.2f} m / {statistics.median(r[0][1] for r in rows):.0f} deg; wrong {sum(r[2] for r in rows)}"
        )


if __name__ == "__main__":
    main()
