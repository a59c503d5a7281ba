#!/usr/bin/env python3
"""Accuracy and latency cost of each HGVL shortcut, on one bundle and query sequence.

    tools/hgvl_shortcuts.py --bundle SITE.plumb --sequence QUERY_DIR --out DIR [--every 3]

Runs `plumb-run replay --method hgvl` once per configuration below (each a small TOML over the
defaults in configs/runtime.toml) and writes DIR/shortcuts.json plus a Markdown table on stdout.
"""
import argparse
import json
import os
import subprocess
import sys

CONFIGS = {
    # Everything on: LightGlue on all 10 retrieved candidates, no re-rank, no early stop.
    "full (LG x10, hybrid)": '[hgvl]\nmodel = "hybrid"\n[hgvl.rerank]\nenabled = false\n[hgvl.early_stop]\nenabled = false\n',
    "default (MNN re-rank, LG on best 4, early stop)": "",
    "re-rank, LG on best 2": "[hgvl.rerank]\nkeep = 2\n",
    "re-rank, LG on best 4, no early stop": "[hgvl.early_stop]\nenabled = false\n",
    "LightGlue 5 layers": "[hgvl.lightglue]\nn_layers = 5\n",
    "query 512 keypoints": "[hgvl.query]\nmax_keypoints = 512\n",
    "no LightGlue (MNN only, 4 candidates)": '[hgvl]\nmatcher = "nn"\n',
    "no LightGlue (MNN only, all 10 candidates)": '[hgvl]\nmatcher = "nn"\n[hgvl.rerank]\nkeep = 10\n[hgvl.early_stop]\nenabled = false\n',
    "PnP threshold 6 px": "[hgvl.pnp]\nmax_reproj_px = 6.0\n",
    "model = points (lifted depth only)": '[hgvl]\nmodel = "points"\n',
    "model = triangulate (seed's local model)": '[hgvl]\nmodel = "triangulate"\n',
}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bundle", required=True)
    ap.add_argument("--sequence", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--only", help="comma-separated config names to run")
    ap.add_argument("--plumb-run", default=os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.expanduser("~/.cache/plumb/target")), "release", "plumb-run"))
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    rows = []
    for i, (name, toml) in enumerate(CONFIGS.items()):
        if a.only and name not in a.only.split(","):
            continue
        cfg = os.path.join(a.out, f"cfg{i}.toml")
        rep = os.path.join(a.out, f"report{i}.json")
        with open(cfg, "w") as f:
            f.write(toml)
        cmd = [a.plumb_run, "replay", "--bundle", a.bundle, "--sequence", a.sequence, "--method", "hgvl", "--every", str(a.every), "--config", cfg, "--report", rep, "--quiet"]
        print("running:", name, file=sys.stderr)
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        r = json.load(open(rep))
        rows.append({"config": name, "toml": toml, "queries": r["queries"], "localized": r["localized"], "recall": r["recall"],
                     "median_rot_deg": r["median_rot_deg"], "median_trans_m": r["median_trans_m"], "latency_ms": r["latency_ms"],
                     "stages_ms": {s: l["p50"] for s, l in r["stages_ms"]}})
    json.dump(rows, open(os.path.join(a.out, "shortcuts.json"), "w"), indent=2)
    keys = ["0.5deg_0.02m", "1.5deg_0.05m", "3deg_0.1m", "5deg_0.5m", "10deg_1m"]
    print("| config | " + " | ".join(keys) + " | median cm | p50 ms | p95 ms | matching p50 ms |")
    print("|---|" + "---|" * (len(keys) + 4))
    for r in rows:
        med = "-" if r["median_trans_m"] is None else f"{100 * r['median_trans_m']:.2f}"
        print(f"| {r['config']} | " + " | ".join(f"{r['recall'][k]:.1f}" for k in keys) +
              f" | {med} | {r['latency_ms']['p50']:.0f} | {r['latency_ms']['p95']:.0f} | {r['stages_ms'].get('matching', 0):.0f} |")


if __name__ == "__main__":
    main()
