#!/usr/bin/env python3
"""What a stricter rival rule would cost: re-judges the published poses of HGVL replay reports
(`plumb-run replay --method hgvl --report R.json`) and counts the correct and wrong poses each
variant of the rival test would turn into "ambiguous". Only published poses can be re-judged
(a refused frame has no pose to score), so this answers "what would a stricter rule refuse",
never "what would a looser one publish".

    tools/hgvl_rival_sweep.py lead-share R.json ...      # min_lead settles only below S exclusive keypoints (S = 0.35 shipped)
    tools/hgvl_rival_sweep.py lead-multiple R.json ...   # ...and only if the winner's own keypoints are M x the rival's
    tools/hgvl_rival_sweep.py weak-rival R.json ...      # rivals under rival.min_inliers judged by the keypoint ratio

The shipped rule is read from configs/runtime.toml and judged by hgvl_acceptance_curve.py's
mirror of acceptance.rs. `weak-rival` counts the poses the shipped rule refuses only because
the keypoint ratio counts from 10 inliers (it finds none in replays made after that change).
shared/hgvl/README.md "A second place" reports the sweeps of 2026-12-24.
"""
import json
import sys

from hgvl_acceptance_curve import rivals, shipped_rule, winner_leads

RIVAL = shipped_rule()["rival"]


def published(paths):
    """(report name, frame, quality, wrong) of every published pose with a rival."""
    for path in paths:
        for f in json.load(open(path))["frames"]:
            q = (f.get("details") or {}).get("quality") or {}
            if f["localized"] and q.get("rival"):
                wrong = (f["rot_err_deg"] or 0) > 10 or (f["trans_err_m"] or 0) > 1
                yield path, f["name"], q, wrong


def ambiguous(q):
    """The shipped rival test (hgvl_acceptance_curve.py, as acceptance.rs)."""
    return rivals(q["rival"], q, RIVAL) and not winner_leads(q["rival"], RIVAL)


def own_keypoints(q):
    r = q["rival"]
    return r["winner_keypoints"] - r["shared_keypoints"], r["exclusive_inliers"], r["winner_keypoints"]


def sweep(name, values, refuses, paths):
    for v in values:
        correct, wrong, frames = 0, 0, []
        for path, frame, q, bad in published(paths):
            if refuses(q, v):
                wrong += bad
                correct += not bad
                frames.append(f"{path.split('/')[-1]}:{frame}{' (wrong)' if bad else ''}")
        print(f"{name} {v}: refuses {correct} correct and {wrong} wrong poses")
        for f in frames[:20]:
            print(f"    {f}")


def settled_by_lead(q):
    return rivals(q["rival"], q, RIVAL) and winner_leads(q["rival"], RIVAL)


def below_the_inlier_floor(q):
    """Ambiguous only because the keypoint ratio counts from the search's floor (10 inliers)."""
    return ambiguous(q) and q["rival"]["inliers"] < RIVAL["min_inliers"]


def main():
    if len(sys.argv) < 3 or sys.argv[1] not in ("lead-share", "lead-multiple", "weak-rival"):
        sys.exit(__doc__)
    mode, paths = sys.argv[1], sys.argv[2:]
    if mode == "lead-share":
        sweep("exclusive share", [0.3, 0.25, 0.2, 0.15], lambda q, s: settled_by_lead(q) and own_keypoints(q)[1] >= s * own_keypoints(q)[2], paths)
    elif mode == "lead-multiple":
        sweep("own-keypoint multiple", [1.5, 2.0, 2.5, 3.0], lambda q, m: settled_by_lead(q) and own_keypoints(q)[0] < m * own_keypoints(q)[1], paths)
    else:
        sweep("keypoint floor", [10], lambda q, _: below_the_inlier_floor(q), paths)


if __name__ == "__main__":
    main()
