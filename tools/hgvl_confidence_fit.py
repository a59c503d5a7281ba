#!/usr/bin/env python3
"""HGVL's published confidence: fit it, and check that it means what it says.

`confidence` in a pose message, a fix and a replay report is, for HGVL, the probability that the
published pose lies within 1.5 deg and 5 cm of the truth (the paper's middle threshold; close
enough to act on), from the evidence of the estimate itself: a logistic model over the fields of
`frames[].details.quality` (shared/hgvl/src/acceptance.rs, `FixQuality`). Its coefficients are
`[hgvl.confidence]` in configs/runtime.toml; shared/hgvl/src/confidence.rs evaluates them.

Input: `plumb-run replay --method hgvl` reports (JSON) of query runs with ground truth:

    plumb-run replay --bundle SITE.plumb --sequence QUERY --method hgvl --every 3 --report R.json

Then:

    tools/hgvl_confidence_fit.py fit   NAME=R.json ...   # coefficients as TOML (fit reports only)
    tools/hgvl_confidence_fit.py check NAME=R.json ...   # reliability of the shipped model per bin

`check` reads the model from configs/runtime.toml (or `--config FILE`) and prints, per bin of
predicted confidence, how many published poses fell in it and the share of them that really was
within 1.5 deg / 5 cm, next to the Brier score of the model and of the old 1 - exp(-inliers/50).
Only published poses count (a frame without a pose has confidence 0). Never check on the
reports you fit on. Pure Python: no packages needed.
"""
import argparse
import json
import math
import os
import sys

try:
    import tomllib
except ImportError:  # Python < 3.11
    tomllib = None

FINE_DEG, FINE_M = 1.5, 0.05
# The model's inputs, in the order of configs/runtime.toml's [hgvl.confidence] keys.
FEATURES = ["ln_inliers", "inlier_ratio", "covered_cells", "ln_position_std_m", "ln_rotation_std_deg", "rms_reproj_px", "rival_ratio", "ln_query_shrink"]
BINS = [0.0, 0.5, 0.8, 0.9, 0.95, 0.99, 1.0000001]


def features(q):
    """The model's inputs from one recorded quality (the same as confidence.rs computes)."""
    rival = q.get("rival")
    rival_ratio = rival["inliers"] / max(q["inliers"], 1) if rival else 0.0
    return [
        math.log(max(q["inliers"], 1)),
        q["inlier_ratio"],
        float(q["covered_cells"]),
        math.log(max(q["position_std_m"], 1e-6)),
        math.log(max(q["rotation_std_deg"], 1e-6)),
        q["rms_reproj_px"],
        rival_ratio,
        math.log(max(q.get("query_shrink", 1.0), 1e-6)),  # reports before the coarser tries: 1
    ]


def samples(path):
    """(features, fine?, inliers) of every published pose of a report."""
    r = json.load(open(path))
    out = []
    for f in r["frames"]:
        if not f.get("localized"):
            continue
        q = (f.get("details") or {}).get("quality")
        if q is None or f.get("rot_err_deg") is None:
            sys.exit(f"{path}: frame {f['name']} has no recorded quality or no ground-truth error")
        fine = f["rot_err_deg"] <= FINE_DEG and f["trans_err_m"] <= FINE_M
        out.append((features(q), fine, q["inliers"], f.get("confidence")))
    return out


def sigmoid(z):
    return 1.0 / (1.0 + math.exp(-z)) if z > -700 else 0.0


def solve(a, b):
    """Gaussian elimination with partial pivoting (a small, dense, symmetric system)."""
    n = len(b)
    m = [row[:] + [b[i]] for i, row in enumerate(a)]
    for c in range(n):
        p = max(range(c, n), key=lambda r: abs(m[r][c]))
        m[c], m[p] = m[p], m[c]
        for r in range(n):
            if r != c and m[c][c] != 0.0:
                k = m[r][c] / m[c][c]
                for j in range(c, n + 1):
                    m[r][j] -= k * m[c][j]
    return [m[i][n] / m[i][i] for i in range(n)]


def fit(xs, ys, l2):
    """Logistic regression by Newton's method on standardised inputs; raw-unit coefficients out."""
    d = len(xs[0])
    mean = [sum(x[j] for x in xs) / len(xs) for j in range(d)]
    std = [max(math.sqrt(sum((x[j] - mean[j]) ** 2 for x in xs) / len(xs)), 1e-9) for j in range(d)]
    zs = [[1.0] + [(x[j] - mean[j]) / std[j] for j in range(d)] for x in xs]
    w = [0.0] * (d + 1)
    for _ in range(50):
        g = [0.0] * (d + 1)
        h = [[0.0] * (d + 1) for _ in range(d + 1)]
        for z, y in zip(zs, ys):
            p = sigmoid(sum(wi * zi for wi, zi in zip(w, z)))
            for i in range(d + 1):
                g[i] += (p - y) * z[i]
                for j in range(d + 1):
                    h[i][j] += p * (1 - p) * z[i] * z[j]
        for i in range(1, d + 1):  # no penalty on the intercept
            g[i] += l2 * w[i]
            h[i][i] += l2
        step = solve(h, g)
        w = [wi - si for wi, si in zip(w, step)]
        if max(abs(s) for s in step) < 1e-9:
            break
    coef = [w[j + 1] / std[j] for j in range(d)]
    intercept = w[0] - sum(c * m for c, m in zip(coef, mean))
    return intercept, coef


def fit_one(model, i, xs, ys):
    """Coefficient i alone by Newton's method, every other one fixed at `model`'s: a term
    for what the fitted inputs cannot see (only samples with x[i] != 0 move it)."""
    intercept, coef = model
    offset = [intercept + sum(c * v for j, (c, v) in enumerate(zip(coef, x)) if j != i) for x in xs]
    w = 0.0
    for _ in range(100):
        g = h = 0.0
        for o, x, y in zip(offset, xs, ys):
            p = sigmoid(o + w * x[i])
            g += (p - y) * x[i]
            h += p * (1 - p) * x[i] * x[i]
        if h <= 0.0:
            sys.exit(f"--only {FEATURES[i]}: no sample has this input away from 0")
        w -= g / h
        if abs(g / h) < 1e-10:
            break
    coef = list(coef)
    coef[i] = w
    return intercept, coef


def predict(model, x):
    intercept, coef = model
    return sigmoid(intercept + sum(c * v for c, v in zip(coef, x)))


def load_model(path):
    if tomllib is None:
        sys.exit("reading the TOML config needs Python 3.11 (tomllib)")
    with open(path, "rb") as f:
        c = tomllib.load(f)["hgvl"]["confidence"]
    return c["intercept"], [c.get(k, 0.0) for k in FEATURES]


def named(args):
    out = []
    for a in args:
        name, _, path = a.partition("=")
        if not path:
            sys.exit(f"{a}: expected NAME=REPORT.json")
        out.append((name, path))
    return out


def reliability(rows, conf):
    """Per bin of predicted confidence: count, mean predicted, observed fine share."""
    lines = []
    for lo, hi in zip(BINS, BINS[1:]):
        sel = [(conf(r), r[1]) for r in rows if lo <= conf(r) < hi]
        if sel:
            lines.append((lo, min(hi, 1.0), len(sel), sum(p for p, _ in sel) / len(sel), sum(y for _, y in sel) / len(sel)))
    return lines


def brier(rows, conf):
    return sum((conf(r) - r[1]) ** 2 for r in rows) / max(len(rows), 1)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("command", choices=["fit", "check"])
    ap.add_argument("reports", nargs="+", help="NAME=REPORT.json")
    ap.add_argument("--l2", type=float, default=1.0, help="ridge penalty on the standardised coefficients (fit)")
    ap.add_argument("--drop", default="", help="comma-separated inputs left out of the fit (their coefficient is 0)")
    ap.add_argument("--only", default="", help="fit this input's coefficient alone, the others as in --config (e.g. ln_query_shrink)")
    here = os.path.dirname(os.path.abspath(__file__))
    ap.add_argument("--config", default=os.path.join(here, "..", "configs", "runtime.toml"), help="runtime config holding [hgvl.confidence] (check)")
    a = ap.parse_args()
    sets = [(name, samples(path)) for name, path in named(a.reports)]
    rows = [r for _, s in sets for r in s]
    if not rows:
        sys.exit("no published poses in these reports")
    if a.command == "fit" and a.only:
        if a.only not in FEATURES:
            sys.exit(f"--only {a.only}: inputs are {', '.join(FEATURES)}")
        i = FEATURES.index(a.only)
        model = fit_one(load_model(a.config), i, [r[0] for r in rows], [1.0 if r[1] else 0.0 for r in rows])
        moved = [r for r in rows if r[0][i] != 0.0]
        print(f"# tools/hgvl_confidence_fit.py fit --only {a.only} on {len(moved)} poses with it ({sum(not r[1] for r in moved)} not within 1.5 deg / 5 cm): {', '.join(n for n, _ in sets)}")
        print(f"{a.only} = {model[1][i]:.6f}")
        return
    if a.command == "fit":
        drop = [k for k in a.drop.split(",") if k]
        unknown = [k for k in drop if k not in FEATURES]
        if unknown:
            sys.exit(f"--drop {','.join(unknown)}: inputs are {', '.join(FEATURES)}")
        used = [i for i, k in enumerate(FEATURES) if k not in drop]
        intercept, coef = fit([[r[0][i] for i in used] for r in rows], [1.0 if r[1] else 0.0 for r in rows], a.l2)
        full = [0.0] * len(FEATURES)
        for i, c in zip(used, coef):
            full[i] = c
        model = (intercept, full)
        print(f"# tools/hgvl_confidence_fit.py fit on {len(rows)} published poses ({sum(not r[1] for r in rows)} not within 1.5 deg / 5 cm): {', '.join(n for n, _ in sets)}")
        print("[hgvl.confidence]")
        print(f"intercept = {model[0]:.6f}")
        for k, c in zip(FEATURES, model[1]):
            print(f"{k} = {c:.6f}")
        return
    model = load_model(a.config)
    new = lambda r: predict(model, r[0])
    old = lambda r: 1.0 - math.exp(-r[2] / 50.0)
    print("| data | published | within 1.5°/5 cm | Brier (model) | Brier (1 - exp(-inliers/50)) |")
    print("|---|---|---|---|---|")
    for name, s in sets + [("all", rows)]:
        print(f"| {name} | {len(s)} | {sum(r[1] for r in s)} | {brier(s, new):.4f} | {brier(s, old):.4f} |")
    # A report of a plumb-run with this model carries the same numbers as this tool computes.
    recorded = [(r[3], new(r)) for r in rows if r[3] is not None]
    if recorded:
        worst = max(abs(a - b) for a, b in recorded)
        print(f"\nrecorded confidence vs this tool's: largest difference {worst:.2e} over {len(recorded)} poses (large: the report was made with another model)")
    print()
    print("| predicted | poses | mean predicted | observed within 1.5°/5 cm |")
    print("|---|---|---|---|")
    for lo, hi, n, p, y in reliability(rows, new):
        print(f"| {lo:.2f}-{hi:.2f} | {n} | {p:.3f} | {y:.3f} |")
    # What a controller acting only above a confidence gets.
    print()
    print("| act at confidence >= | poses kept | within 1.5°/5 cm among them | not within, kept |")
    print("|---|---|---|---|")
    for t in (0.0, 0.5, 0.8, 0.9, 0.95, 0.99):
        kept = [r for r in rows if new(r) >= t]
        fine = sum(r[1] for r in kept)
        print(f"| {t:.2f} | {len(kept)} ({100 * len(kept) / len(rows):.1f} %) | {100 * fine / max(len(kept), 1):.1f} % | {len(kept) - fine} |")


if __name__ == "__main__":
    main()
