#!/usr/bin/env python3
"""Small checks behind the hall-preset figures of shared/hgvl/README.md and
offline-builder/README.md ("Site scale"). Plain Python, no packages.

    tools/hall_preset_checks.py poses DATASET EVERY > poses.txt
        every EVERY-th frame's pose.txt as named poses (`name tx ty tz qx qy qz qw`), the input
        of `plumb-build render --poses` (the rasteriser timing: 40 keyframe poses = EVERY 51)
    tools/hall_preset_checks.py ratios R.json ...
        correct (<= 10 deg / 1 m) published poses of `plumb-run replay --method hgvl` reports
        and the lowest inlier ratios among them (what `min_inlier_ratio` would turn away)
    tools/hall_preset_checks.py ranks R.json MAPPING QUERY [--max-m 3] [--max-deg 45]
        for each frame of a replay (run with a large `[hgvl.retrieval] k`), the candidates'
        ranks that are keyframes of the true place (within max-m and max-deg of the query's
        ground truth): does retrieval bring the true place in?
    tools/hall_preset_checks.py compare NAME=R.json ...
        one markdown row per replay report: localised share, wrong poses, recall at
        0.5/2, 1.5/5 and 10/1, and p50 / p95 of the re-rank, PnP and total latency (ms);
        with several reports, an "all" row over their queries (the READMEs' aggregate rows)
"""
import json
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from work_poses_eval import quat_of, read_pose  # noqa: E402  (pose.txt -> (R, t); R -> (qx, qy, qz, qw))


def frame_names(dataset):
    with open(f"{dataset}/timestamps.txt") as f:
        return [line.split()[0] for line in f if line.strip()]


def poses(dataset, every):
    for name in frame_names(dataset)[::every]:
        r, t = read_pose(f"{dataset}/{name}.pose.txt")
        x, y, z, w = quat_of(r)
        print(f"{name} {t[0]} {t[1]} {t[2]} {x} {y} {z} {w}")


def is_wrong(f):
    return (f["rot_err_deg"] or 0) > 10 or (f["trans_err_m"] or 0) > 1


def ratios(paths):
    rows = []
    for path in paths:
        with open(path) as fh:
            report = json.load(fh)
        for f in report["frames"]:
            if f["localized"] and not is_wrong(f):
                rows.append((f["details"]["quality"]["inlier_ratio"], path, f["name"]))
    rows.sort()
    print(f"{len(paths)} reports, {len(rows)} correct published poses; lowest inlier ratios:")
    for ratio, path, name in rows[:5]:
        print(f"  {ratio:.3f}  {path}  {name}")


def ranks(path, mapping, query, max_m, max_deg):
    forward = lambda r: (r[0][2], r[1][2], r[2][2])
    with open(path) as fh:
        report = json.load(fh)
    for f in report["frames"]:
        r_true, t_true = read_pose(f"{query}/{f['name']}.pose.txt")
        cands = f["details"].get("candidates") or []
        err = f["trans_err_m"]
        print(f"{f['name']}: {len(cands)} candidates, error {err if err is None else round(err, 3)} m")
        for rank, c in enumerate(cands, 1):
            r, t = read_pose(f"{mapping}/{c['name']}.pose.txt")
            d = math.dist(t, t_true)
            cos = max(-1.0, min(1.0, sum(a * b for a, b in zip(forward(r), forward(r_true)))))
            angle = math.degrees(math.acos(cos))
            if d <= max_m and angle <= max_deg:
                print(f"  rank {rank:4}  {c['name']}  {d:.1f} m  {angle:.0f} deg  score {c['global_score']:.3f}  nn {c['nn_matches']}")


RECALL_KEYS = ("0.5deg_0.02m", "1.5deg_0.05m", "10deg_1m")


def compare(specs):
    print("| replay | queries | localised % | wrong | 0.5/2 | 1.5/5 | 10/1 | rerank p50 / p95 | pnp p50 / p95 | total p50 / p95 |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    total = dict.fromkeys(["queries", "localized", "wrong", *RECALL_KEYS], 0.0)
    for spec in specs:
        name, _, path = spec.partition("=")
        with open(path) as fh:
            report = json.load(fh)
        stages = dict(report["stages_ms"])
        cost = lambda s: f"{s['p50']:.1f} / {s['p95']:.1f}"
        recall = report["recall"]
        cells = " | ".join(f"{recall[k]:.1f}" for k in RECALL_KEYS)
        localised = 100.0 * report["localized"] / report["queries"]
        print(
            f"| {name} | {report['queries']} | {localised:.1f} | {report['wrong_poses']} | {cells} | "
            f"{cost(stages['rerank'])} | {cost(stages['pnp'])} | {cost(report['latency_ms'])} |"
        )
        total["queries"] += report["queries"]
        total["localized"] += report["localized"]
        total["wrong"] += report["wrong_poses"]
        for k in RECALL_KEYS:
            total[k] += recall[k] * report["queries"] / 100.0
    if len(specs) > 1 and total["queries"]:
        n = total["queries"]
        cells = " | ".join(f"{100.0 * total[k] / n:.1f}" for k in RECALL_KEYS)
        print(f"| all | {n:.0f} | {100.0 * total['localized'] / n:.1f} | {total['wrong']:.0f} | {cells} | | | |")


def main(argv):
    if len(argv) >= 3 and argv[0] == "poses":
        poses(argv[1], int(argv[2]))
    elif len(argv) >= 2 and argv[0] == "ratios":
        ratios(argv[1:])
    elif len(argv) >= 4 and argv[0] == "ranks":
        opt = lambda flag, default: float(argv[argv.index(flag) + 1]) if flag in argv else default
        ranks(argv[1], argv[2], argv[3], opt("--max-m", 3.0), opt("--max-deg", 45.0))
    elif len(argv) >= 2 and argv[0] == "compare":
        compare(argv[1:])
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main(sys.argv[1:])
