#!/usr/bin/env python3
"""What HGVL's coarser tries ([hgvl.query] coarse_levels) change, from pairs of
`plumb-run replay --method hgvl` reports of the same frames: BEFORE without them
(`coarse_levels = 0`) and AFTER with them. Plain Python, no packages.

    tools/hgvl_coarse_compare.py table NAME=BEFORE.json,AFTER.json ...
        one markdown row per pair: localised, wrong, recall at 0.5/2, 1.5/5 and 10/1 before ->
        after, frames the coarser tries published (and at which shrink), and an "all" row
    tools/hgvl_coarse_compare.py frames NAME=BEFORE.json,AFTER.json ...
        every frame a coarser try published: its error, confidence, inliers and tries
    tools/hgvl_coarse_compare.py calibration NAME=BEFORE.json,AFTER.json ...
        the published confidence of the coarse poses against how many are within 1.5 deg / 5 cm,
        per bin and in all (mean predicted, observed share, Brier score)
    tools/hgvl_coarse_compare.py second REPORT.json ...
        the frames that reached a second coarser try, split by whether the first coarser try
        solved a pose (its inliers > 0), and how many of each the second try localised: the
        evidence for [hgvl.query] coarse_needs_pose (plain reports, no pairs)
"""
import json
import sys

RECALL = ("0.5deg_0.02m", "1.5deg_0.05m", "10deg_1m")


def load(spec):
    name, _, paths = spec.partition("=")
    before, after = paths.split(",")
    with open(before) as fb, open(after) as fa:
        return name, json.load(fb), json.load(fa)


def coarse_poses(report):
    """Frames whose published pose came from a coarser try."""
    out = []
    for f in report["frames"]:
        tries = (f.get("details") or {}).get("coarse") or []
        if f["localized"] and tries and tries[-1]["failure"] is None:
            out.append((f, tries))
    return out


def within(f, deg, m):
    return f["localized"] and f["rot_err_deg"] <= deg and f["trans_err_m"] <= m


def table(specs):
    print("| replay | queries | localised | wrong | 0.5°/2 cm | 1.5°/5 cm | 10°/1 m | published by a coarser try (0.71 / 0.5) |")
    print("|---|---|---|---|---|---|---|---|")
    tot = {"n": 0, "lb": 0, "la": 0, "wb": 0, "wa": 0, "c": 0}
    rec = {k: [0.0, 0.0] for k in RECALL}
    for spec in specs:
        name, b, a = load(spec)
        assert b["queries"] == a["queries"], f"{name}: different frames"
        n = a["queries"]
        cp = coarse_poses(a)
        first = sum(1 for _, t in cp if len(t) == 1)
        cells = " | ".join(f"{b['recall'][k]:.1f} -> {a['recall'][k]:.1f}" for k in RECALL)
        print(f"| {name} | {n} | {b['localized']} -> {a['localized']} | {b['wrong_poses']} -> {a['wrong_poses']} | {cells} | {len(cp)} ({first} / {len(cp) - first}) |")
        tot["n"] += n
        tot["lb"] += b["localized"]
        tot["la"] += a["localized"]
        tot["wb"] += b["wrong_poses"]
        tot["wa"] += a["wrong_poses"]
        tot["c"] += len(cp)
        for k in RECALL:
            rec[k][0] += b["recall"][k] * n / 100.0
            rec[k][1] += a["recall"][k] * n / 100.0
    if len(specs) > 1 and tot["n"]:
        n = tot["n"]
        cells = " | ".join(f"{100 * rec[k][0] / n:.1f} -> {100 * rec[k][1] / n:.1f}" for k in RECALL)
        print(
            f"| all | {n} | {100 * tot['lb'] / n:.1f} -> {100 * tot['la'] / n:.1f} % | {tot['wb']} -> {tot['wa']} | {cells} | {tot['c']} |"
        )


def frames(specs):
    for spec in specs:
        name, _, a = load(spec)
        for f, tries in coarse_poses(a):
            shrinks = " ".join(f"{t['scale']:.2f}:{t['keypoints']}kp/{t['inliers']}in" for t in tries)
            print(
                f"{name} {f['name']}: {f['rot_err_deg']:.2f} deg / {100 * f['trans_err_m']:.1f} cm, "
                f"confidence {f['confidence']:.3f}, {f['inliers']} inliers; tries {shrinks}"
            )


def calibration(specs):
    poses = [f for spec in specs for f, _ in coarse_poses(load(spec)[2])]
    print("| predicted | poses | mean predicted | observed within 1.5°/5 cm | within 3°/10 cm |")
    print("|---|---|---|---|---|")
    for lo, hi in ((0.0, 0.5), (0.5, 0.8), (0.8, 0.9), (0.9, 0.95), (0.95, 1.01)):
        sel = [f for f in poses if lo <= f["confidence"] < hi]
        if not sel:
            continue
        mean = sum(f["confidence"] for f in sel) / len(sel)
        fine = sum(within(f, 1.5, 0.05) for f in sel) / len(sel)
        mid = sum(within(f, 3.0, 0.10) for f in sel) / len(sel)
        print(f"| {lo:.2f}-{min(hi, 1.0):.2f} | {len(sel)} | {mean:.3f} | {fine:.3f} | {mid:.3f} |")
    if poses:
        mean = sum(f["confidence"] for f in poses) / len(poses)
        fine = [within(f, 1.5, 0.05) for f in poses]
        brier = sum((f["confidence"] - y) ** 2 for f, y in zip(poses, fine)) / len(poses)
        print(f"\n{len(poses)} coarse poses: mean predicted {mean:.3f}, observed within 1.5°/5 cm {sum(fine) / len(poses):.3f}, Brier {brier:.4f}")


def second(paths):
    # (first try solved a pose, localised) -> frames; and the first try's inliers of the localised
    counts, first_inliers = {}, []
    for path in paths:
        with open(path) as f:
            report = json.load(f)
        for fr in report["frames"]:
            tries = (fr.get("details") or {}).get("coarse") or []
            if len(tries) < 2:
                continue
            key = (tries[0]["inliers"] > 0, fr["localized"])
            counts[key] = counts.get(key, 0) + 1
            if fr["localized"]:
                first_inliers.append(tries[0]["inliers"])
    for solved in (False, True):
        n = counts.get((solved, False), 0) + counts.get((solved, True), 0)
        label = "solved a pose" if solved else "solved no pose"
        print(f"first coarser try {label}: {n} frames reached the second, {counts.get((solved, True), 0)} localised there")
    print(f"first coarser try's inliers of the frames localised at the second: {sorted(first_inliers)}")


def main(argv):
    if len(argv) < 3 or argv[1] not in ("table", "frames", "calibration", "second"):
        sys.exit(__doc__)
    {"table": table, "frames": frames, "calibration": calibration, "second": second}[argv[1]](argv[2:])


if __name__ == "__main__":
    main(sys.argv)
