#!/usr/bin/env python3
"""The appearance check's trade-off ([hgvl.acceptance.appearance] min_margin), re-judged from
`plumb-run replay --method hgvl` reports recorded with the check on but refusing nothing
(`min_margin = -2.0`: every strong enough rival is rendered and both correlations are kept in
`details.quality.appearance`). Plain Python, no packages.

    tools/hgvl_appearance_curve.py curve [--margins 0,0.05,...] NAME=REPORT.json ...
        per margin: poses published, wrong (> 10 deg or > 1 m), correct poses the margin
        would refuse, summed over the reports, and the widest margin that publishes no wrong
        pose
    tools/hgvl_appearance_curve.py table --margin M NAME=REPORT.json ...
        one markdown row per report at margin M: localised, wrong, recall at 0.5/2, 1.5/5 and
        10/1 with the check off -> at M, the frames it renders and refuses
    tools/hgvl_appearance_curve.py frames NAME=REPORT.json ...
        every rendered frame: its error, the two correlations and their difference, worst first
    --min-rival-inliers N (any command): count only the checks whose rival had N inliers or
        more, to emulate a higher `min_rival_inliers` than the report was recorded with

A frame the check refuses gives no pose; a frame whose first try is refused for thin evidence
and whose coarser try is refused by the check gives none either, so re-judging the published
poses of a record-only run is exactly the run with that margin (replays give no prior, so the
prior exemption never applies).
"""
import argparse
import json

RECALL = (("0.5deg_0.02m", 0.5, 0.02), ("1.5deg_0.05m", 1.5, 0.05), ("10deg_1m", 10.0, 1.0))


def load(spec):
    name, _, path = spec.partition("=")
    with open(path) as f:
        return name, json.load(f)


def wrong(f):
    return f["localized"] and (f["rot_err_deg"] > 10.0 or f["trans_err_m"] > 1.0)


# Re-judge only checks whose rival had at least this many inliers (--min-rival-inliers): a
# report recorded with a lower `min_rival_inliers` answers for any higher one.
MIN_RIVAL_INLIERS = 0


def check_of(f):
    q = (f.get("details") or {}).get("quality") or {}
    a = q.get("appearance")
    if not a or a.get("winner_ncc") is None or a.get("rival_ncc") is None:
        return None
    if ((q.get("rival") or {}).get("inliers") or 0) < MIN_RIVAL_INLIERS:
        return None
    return a["winner_ncc"], a["rival_ncc"]


def refused(f, margin):
    c = check_of(f)
    return f["localized"] and c is not None and c[0] - c[1] <= margin


def published(report, margin):
    """The frames published at `margin` (None: the check off)."""
    return [f for f in report["frames"] if f["localized"] and (margin is None or not refused(f, margin))]


def recall(report, margin, deg, m):
    frames = report["frames"]
    ok = sum(1 for f in published(report, margin) if f["rot_err_deg"] <= deg and f["trans_err_m"] <= m)
    return 100.0 * ok / max(1, len(frames))


def curve(reports, margins):
    print("| min_margin | published | wrong | correct refused |")
    print("|---:|---:|---:|---:|")
    best = None
    for mg in [None] + margins:
        pub = sum(len(published(r, mg)) for _, r in reports)
        bad = sum(1 for _, r in reports for f in published(r, mg) if wrong(f))
        lost = sum(1 for _, r in reports for f in r["frames"] if mg is not None and refused(f, mg) and not wrong(f))
        print(f"| {'off' if mg is None else mg} | {pub} | {bad} | {lost} |")
        if mg is not None and bad == 0 and best is None:
            best = mg
    print(f"\nsmallest margin of these with no wrong pose: {best}")


def table(reports, margin):
    print("| data | localised | wrong | 0.5/2 | 1.5/5 | 10/1 | rendered | refused (wrong) |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    tot = {"n": 0, "loc": [0, 0], "bad": [0, 0], "rec": [[0, 0] for _ in RECALL], "rendered": 0, "ref": 0, "refw": 0}
    for name, r in reports:
        n = len(r["frames"])
        loc = [len(published(r, None)), len(published(r, margin))]
        bad = [sum(1 for f in published(r, mg) if wrong(f)) for mg in (None, margin)]
        recs = [[recall(r, mg, d, m) for mg in (None, margin)] for _, d, m in RECALL]
        rendered = sum(1 for f in r["frames"] if check_of(f) is not None)
        ref = [f for f in r["frames"] if refused(f, margin)]
        refw = sum(1 for f in ref if wrong(f))
        cells = " | ".join(f"{a:.1f} -> {b:.1f}" for a, b in recs)
        print(f"| {name} | {loc[0]} -> {loc[1]} / {n} | {bad[0]} -> {bad[1]} | {cells} | {rendered} | {len(ref)} ({refw}) |")
        tot["n"] += n
        for i in range(2):
            tot["loc"][i] += loc[i]
            tot["bad"][i] += bad[i]
            for j in range(len(RECALL)):
                tot["rec"][j][i] += recs[j][i] * n / 100.0
        tot["rendered"] += rendered
        tot["ref"] += len(ref)
        tot["refw"] += refw
    n = max(1, tot["n"])
    cells = " | ".join(f"{100 * a / n:.1f} -> {100 * b / n:.1f}" for a, b in tot["rec"])
    print(f"| all | {tot['loc'][0]} -> {tot['loc'][1]} / {tot['n']} | {tot['bad'][0]} -> {tot['bad'][1]} | {cells} | {tot['rendered']} | {tot['ref']} ({tot['refw']}) |")


def frames(reports):
    rows = []
    for name, r in reports:
        for f in r["frames"]:
            c = check_of(f)
            if c is None or not f["localized"]:
                continue
            rival = f["details"]["quality"].get("rival") or {}
            rows.append((c[0] - c[1], name, f, c, rival))
    rows.sort(key=lambda x: x[0])
    print("| data | frame | rot deg | trans m | winner ncc | rival ncc | difference | rival inliers / winner | apart |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---|")
    for d, name, f, c, rv in rows:
        mark = " **wrong**" if wrong(f) else ""
        print(f"| {name} | {f['name']}{mark} | {f['rot_err_deg']:.2f} | {f['trans_err_m']:.3f} | {c[0]:.3f} | {c[1]:.3f} | {d:+.3f} | "
              f"{rv.get('inliers')} / {f['inliers']} | {rv.get('apart_m', 0):.1f} m {rv.get('apart_deg', 0):.0f} deg |")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("curve")
    c.add_argument("--margins", default="-0.1,-0.05,0,0.02,0.05,0.08,0.1,0.15,0.2,0.3")
    c.add_argument("reports", nargs="+")
    t = sub.add_parser("table")
    t.add_argument("--margin", type=float, required=True)
    t.add_argument("reports", nargs="+")
    fr = sub.add_parser("frames")
    fr.add_argument("reports", nargs="+")
    for p in (c, t, fr):
        p.add_argument("--min-rival-inliers", type=int, default=0,
                       help="only checks whose rival had this many inliers count (emulates a higher min_rival_inliers)")
    a = ap.parse_args()
    global MIN_RIVAL_INLIERS
    MIN_RIVAL_INLIERS = a.min_rival_inliers
    reports = [load(s) for s in a.reports]
    if a.cmd == "curve":
        curve(reports, [float(x) for x in a.margins.split(",")])
    elif a.cmd == "table":
        table(reports, a.margin)
    else:
        frames(reports)


if __name__ == "__main__":
    main()
