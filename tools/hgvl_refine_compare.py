#!/usr/bin/env python3
"""What HGVL's refinement at the estimate ([hgvl.refine]) does, from replay reports.

Record the same bundle and query run with the refinement off and on (or any two configs):

    printf '[hgvl.refine]\\nenabled = false\\n' > refine-off.toml
    plumb-run replay --bundle B --sequence Q --method hgvl --every 3 --config refine-off.toml --report off.json
    plumb-run replay --bundle B --sequence Q --method hgvl --every 3 --report on.json

Then:

    tools/hgvl_refine_compare.py table NAME=off.json NAME=on.json ...   # one row per report
    tools/hgvl_refine_compare.py frames off.json on.json                # frames that changed bin or outcome

Recall is in % of all replayed queries (a miss counts against it); wrong = published poses more
than 10 deg or 1 m off. Standard library only.
"""
import argparse
import json
import statistics

BINS = [(0.5, 0.02), (1.5, 0.05), (10.0, 1.0)]


def load(path):
    with open(path) as f:
        return json.load(f)["frames"]


def within(f, deg, m):
    return f["localized"] and f["rot_err_deg"] <= deg and f["trans_err_m"] <= m


def row(name, frames):
    n = len(frames)
    localised = [f for f in frames if f["localized"]]
    wrong = sum(1 for f in localised if f["rot_err_deg"] > 10 or f["trans_err_m"] > 1)
    recall = [100.0 * sum(within(f, d, m) for f in frames) / n for d, m in BINS]
    refined = [f["details"].get("refinement") for f in localised]
    refined = [r for r in refined if r]
    applied = sum(1 for r in refined if r["applied"])
    guided = statistics.median([r["guided_matches"] for r in refined]) if refined else 0
    ms = statistics.median([r["ms"] for r in refined]) if refined else 0.0
    trans = statistics.median([f["trans_err_m"] * 100 for f in localised]) if localised else float("nan")
    cells = " | ".join(f"{r:.1f}" for r in recall)
    return f"| {name} | {n} | {cells} | {wrong} | {trans:.2f} | {applied}/{len(localised)} | {guided:.0f} | {ms:.1f} |"


def table(args):
    print("| replay | queries | 0.5°/2 cm | 1.5°/5 cm | 10°/1 m | wrong | median cm | refined | guided matches (median) | refine ms (p50) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for spec in args.reports:
        name, _, path = spec.partition("=")
        print(row(name, load(path)))


def frames(args):
    a, b = load(args.before), load(args.after)
    by_name = {f["name"]: f for f in b}
    for x in a:
        y = by_name.get(x["name"])
        if y is None:
            continue
        if x["localized"] != y["localized"]:
            # Published on one side only: the pose's error, and why the other side gave none.
            shown, missing = (x, y) if x["localized"] else (y, x)
            arrow = "published -> no pose" if x["localized"] else "no pose -> published"
            print(
                f"{x['name']}: {arrow}; {shown['rot_err_deg']:.3f} deg {100 * shown['trans_err_m']:.2f} cm, "
                f"{shown['inliers']} inliers; no pose: {missing['failure']}"
            )
            continue
        if not x["localized"]:
            continue
        if [within(x, d, m) for d, m in BINS] == [within(y, d, m) for d, m in BINS]:
            continue
        r = y["details"].get("refinement") or {}
        print(
            f"{x['name']}: {x['rot_err_deg']:.3f} deg {100 * x['trans_err_m']:.2f} cm -> {y['rot_err_deg']:.3f} deg "
            f"{100 * y['trans_err_m']:.2f} cm; inliers {x['inliers']}, guided {r.get('guided_matches')}, "
            f"refined inliers {r.get('inliers')}/{r.get('correspondences')}, applied {r.get('applied')}"
        )


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("table", help="one row per NAME=report.json")
    t.add_argument("reports", nargs="+")
    t.set_defaults(run=table)
    f = sub.add_parser("frames", help="frames whose recall bin or outcome (published or not) changed between two reports")
    f.add_argument("before")
    f.add_argument("after")
    f.set_defaults(run=frames)
    args = p.parse_args()
    args.run(args)


if __name__ == "__main__":
    main()
