#!/usr/bin/env python3
"""What a stricter rival rule would cost: re-judges the published poses of HGVL replay reports
(`plumb-run replay --method hgvl --report R.json`) and counts the correct and wrong poses each
variant of the rival test would turn into "ambiguous". Only published poses can be re-judged
(a refused frame has no pose to score), so this answers "what would a stricter rule refuse",
never "what would a looser one publish".

    tools/hgvl_rival_sweep.py lead-share R.json ...      # min_lead settles only below S exclusive keypoints (S = 0.35 shipped)
    tools/hgvl_rival_sweep.py lead-multiple R.json ...   # ...and only if the winner's own keypoints are M x the rival's
    tools/hgvl_rival_sweep.py weak-rival R.json ...      # rivals under rival.min_inliers judged by the keypoint ratio

The shipped values are those of configs/runtime.toml (2026-12-24): rival.min_inliers 20,
max_ratio 0.35, max_keypoint_ratio 0.6, min_lead 0.3. shared/hgvl/README.md "A second place"
reports the sweeps of that day.
"""
import json
import sys

MIN_INLIERS, MAX_RATIO, MAX_KEYPOINT_RATIO, MIN_LEAD = 20, 0.35, 0.6, 0.3


def published(paths):
    """(report name, frame, quality, wrong) of every published pose with a rival."""
    for path in paths:
        for f in json.load(open(path))["frames"]:
            q = (f.get("details") or {}).get("quality") or {}
            if f["localized"] and q.get("rival"):
                wrong = (f["rot_err_deg"] or 0) > 10 or (f["trans_err_m"] or 0) > 1
                yield path, f["name"], q, wrong


def parts(q):
    r = q["rival"]
    w, shared, own = r["winner_keypoints"], r["shared_keypoints"], r["exclusive_inliers"]
    return r, w, shared, own


def rivals(q, keypoint_floor=MIN_INLIERS):
    r, w, shared, own = parts(q)
    by_inliers = r["inliers"] >= MIN_INLIERS and r["inliers"] >= MAX_RATIO * q["inliers"]
    by_keypoints = r["inliers"] >= keypoint_floor and own + shared >= MAX_KEYPOINT_RATIO * w
    return by_inliers or by_keypoints


def leads(q, share=MAX_RATIO, multiple=0.0):
    r, w, shared, own = parts(q)
    return shared >= own and own < share * w and (w - shared) >= MIN_LEAD * w and (w - shared) >= multiple * own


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


def main():
    if len(sys.argv) < 3 or sys.argv[1] not in ("lead-share", "lead-multiple", "weak-rival"):
        sys.exit(__doc__)
    mode, paths = sys.argv[1], sys.argv[2:]
    if mode == "lead-share":
        sweep("exclusive share", [0.3, 0.25, 0.2, 0.15], lambda q, s: rivals(q) and leads(q) and not leads(q, share=s), paths)
    elif mode == "lead-multiple":
        sweep("own-keypoint multiple", [1.5, 2.0, 2.5, 3.0], lambda q, m: rivals(q) and leads(q) and not leads(q, multiple=m), paths)
    else:
        sweep("keypoint floor", [10], lambda q, floor: rivals(q, floor) and not rivals(q) and not leads(q), paths)


if __name__ == "__main__":
    main()
