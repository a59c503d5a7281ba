#!/usr/bin/env python3
"""The weak-fix confidence floor ([hgvl.acceptance.weak]) swept over HGVL replay reports.

A fix with fewer than `below_inliers` inliers (with `--rival-only`: and a rival, as
`only_with_rival = true`) is published only with `confidence` (the logistic P(within
1.5 deg / 5 cm), shared/hgvl/README.md "Confidence") of at least `min_confidence`. This tool re-judges replays recorded with that floor off (the rest of the
rule on, the default otherwise):

    printf '[hgvl.acceptance.weak]\\nmin_confidence = 0.0\\nrecord_renders = true\\n' > weak-off.toml
    plumb-run replay --bundle B --sequence Q --method hgvl --config weak-off.toml --report R.json

and prints, per (below_inliers, min_confidence), the wrong poses (> 10 deg or > 1 m) still
published and the correct ones (within 10 deg / 1 m) the floor refuses, over every report given:

    tools/hgvl_weak_fix_sweep.py sweep R1.json R2.json ...
    tools/hgvl_weak_fix_sweep.py frames R1.json ...      # every wrong pose with its quality
    tools/hgvl_weak_fix_sweep.py vouch R1.json ...       # `vouch_ncc` swept at the floor (0.9 below 70)
    tools/hgvl_weak_fix_sweep.py totals R1.json ...      # counts summed over replays (tables of sums)

A weak-off replay with `record_renders = true` renders the map at every weak fix
(`[hgvl.acceptance.weak] vouch_ncc`'s evidence; plumb-run of 2026-12-25 did so whenever
`min_confidence = 0`); reports of plumb-run before 2026-12-25 hold renders only where a rival
was rendered.

Replay every frame (no --every): the wrong poses that led to this floor sat between the
frames an every-3rd replay looks at. Standard library only.
"""
import argparse
import json


def published(paths):
    for path in paths:
        with open(path) as f:
            report = json.load(f)
        for fr in report["frames"]:
            if not fr["localized"]:
                continue
            q = fr["details"]["quality"]
            wrong = fr["rot_err_deg"] > 10.0 or fr["trans_err_m"] > 1.0
            yield path, fr, q, wrong


def sweep(paths, below, confidences, rival_only):
    rows = list(published(paths))
    print(f"{len(rows)} published poses, {sum(w for *_, w in rows)} wrong, in {len(paths)} reports")
    print("| below_inliers | min_confidence | wrong published | correct refused | of them within 1.5 deg / 5 cm |")
    print("|---|---|---|---|---|")
    for b in below:
        for c in confidences:
            refused = [(fr, w) for _, fr, q, w in rows if q["inliers"] < b and (not rival_only or q.get("rival")) and not fr["confidence"] >= c]
            kept_wrong = sum(w for *_, w in rows) - sum(w for _, w in refused)
            fine = sum(1 for fr, w in refused if not w and fr["rot_err_deg"] <= 1.5 and fr["trans_err_m"] <= 0.05)
            print(f"| {b} | {c} | {kept_wrong} | {sum(1 for _, w in refused if not w)} | {fine} |")


def vouch(paths, below, confidence, nccs, lead):
    """`vouch_ncc` swept at one floor: of the weak fixes the floor refuses, those the map's
    render at the fix vouches for (winner correlation >= ncc and >= lead over the rival's)."""
    rows = list(published(paths))
    refused = [(fr, q, w) for _, fr, q, w in rows if q["inliers"] < below and not fr["confidence"] >= confidence]
    seen = [(fr, (q.get("appearance") or {}), w) for fr, q, w in refused if (q.get("appearance") or {}).get("winner_ncc") is not None]
    print(f"{len(refused)} weak fixes under confidence {confidence} below {below} inliers, {sum(w for *_, w in refused)} wrong; "
          f"{len(seen)} with the winner's render compared")
    print("wrong, by render correlation: " + ", ".join(f"{a['winner_ncc']:.2f}" for _, a, w in sorted(seen, key=lambda s: s[1]["winner_ncc"]) if w))
    correct = sorted(a["winner_ncc"] for _, a, w in seen if not w)
    if correct:
        print(f"correct: median render correlation {correct[len(correct) // 2]:.2f}, lowest {correct[0]:.2f}")
    print("| vouch_ncc | wrong vouched for | correct vouched for | of them within 1.5 deg / 5 cm | correct still refused |")
    print("|---|---|---|---|---|")
    for n in nccs:
        ok = [(fr, w) for fr, a, w in seen if a["winner_ncc"] >= n and (a.get("rival_ncc") is None or a["winner_ncc"] - a["rival_ncc"] >= lead)]
        fine = sum(1 for fr, w in ok if not w and fr["rot_err_deg"] <= 1.5 and fr["trans_err_m"] <= 0.05)
        correct = sum(1 for _, w in ok if not w)
        print(f"| {n} | {sum(w for _, w in ok)} | {correct} | {fine} | {sum(1 for *_, w in refused if not w) - correct} |")


def reason(failure):
    """A refusal's kind, from the message `plumb-run replay` records."""
    kinds = [("weak fix", "weak fix"), ("looks as much like", "ambiguous (renders)"), ("ambiguous", "ambiguous (rival)"),
             ("best pose has", "PnP under 15 inliers"), ("correspondences, at least", "too few correspondences"),
             ("image cells", "inliers in too few cells"), ("distinct query keypoints", "too few inlier keypoints"),
             ("inlier ratio", "low inlier ratio"), ("std", "loose pose")]
    for needle, kind in kinds:
        if needle in failure:
            return kind
    return "under 25 inliers" if failure.startswith("pose not trusted:") and "inliers," in failure else "other"


def totals(paths):
    """Counts summed over replays (every frame): localised, wrong, fine bins, fixes the renders
    vouched for, refusals by kind, and what the coarser tries found."""
    n = localised = wrong = fine = mid = vouched = 0
    kinds, reached, found = {}, {}, {}
    for path in paths:
        with open(path) as f:
            report = json.load(f)
        for fr in report["frames"]:
            n += 1
            d = fr.get("details") or {}
            for level, c in enumerate(d.get("coarse") or [], 1):
                reached[level] = reached.get(level, 0) + 1
                found[level] = found.get(level, 0) + (c.get("failure") is None)
            if not fr["localized"]:
                k = reason(fr.get("failure") or "")
                kinds[k] = kinds.get(k, 0) + 1
                continue
            localised += 1
            rot, trans = fr["rot_err_deg"], fr["trans_err_m"]
            wrong += rot > 10.0 or trans > 1.0
            fine += rot <= 0.5 and trans <= 0.02
            mid += rot <= 1.5 and trans <= 0.05
            vouched += bool((d.get("quality") or {}).get("vouched_by_render"))
    print(f"{n} frames in {len(paths)} reports: {localised} localised ({100 * localised / max(n, 1):.1f} %), {wrong} wrong, "
          f"{fine} within 0.5 deg / 2 cm, {mid} within 1.5 deg / 5 cm, {vouched} vouched for by their render")
    print("not localised: " + ", ".join(f"{k} {v}" for k, v in sorted(kinds.items(), key=lambda kv: -kv[1])))
    print("coarser tries: " + ", ".join(f"level {lv} reached by {reached[lv]}, published {found[lv]}" for lv in sorted(reached)))


def frames(paths):
    for path, fr, q, wrong in published(paths):
        if wrong:
            rival = q.get("rival") or {}
            print(f"{path} {fr['name']}: {fr['rot_err_deg']:.1f} deg / {fr['trans_err_m']:.2f} m off, {q['inliers']} inliers, "
                  f"ratio {q['inlier_ratio']:.2f}, rms {q['rms_reproj_px']:.2f} px, {q['covered_cells']} cells, "
                  f"confidence {fr['confidence']:.3f}, rival {rival.get('inliers', '-')}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("sweep")
    s.add_argument("reports", nargs="+")
    s.add_argument("--below", default="50,60,70,80,100")
    s.add_argument("--confidence", default="0.8,0.85,0.9,0.95")
    s.add_argument("--rival-only", action="store_true", help="only a weak fix with a rival needs the confidence")
    v = sub.add_parser("vouch", help="[hgvl.acceptance.weak] vouch_ncc swept at one floor")
    v.add_argument("reports", nargs="+")
    v.add_argument("--below", type=int, default=70)
    v.add_argument("--confidence", type=float, default=0.9)
    v.add_argument("--ncc", default="0.6,0.65,0.7,0.75,0.8,0.85")
    v.add_argument("--lead", type=float, default=0.1, help="vouch_lead: the winner's render over the rival's")
    t = sub.add_parser("totals", help="counts summed over replays: localised, wrong, recall bins, vouched, refusals, coarser tries")
    t.add_argument("reports", nargs="+")
    f = sub.add_parser("frames")
    f.add_argument("reports", nargs="+")
    a = ap.parse_args()
    if a.cmd == "sweep":
        sweep(a.reports, [int(v) for v in a.below.split(",")], [float(v) for v in a.confidence.split(",")], a.rival_only)
    elif a.cmd == "totals":
        totals(a.reports)
    elif a.cmd == "vouch":
        vouch(a.reports, a.below, a.confidence, [float(v) for v in a.ncc.split(",")], a.lead)
    else:
        frames(a.reports)


if __name__ == "__main__":
    main()
