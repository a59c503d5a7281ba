#!/usr/bin/env python3
"""Side-by-side PnP benchmark: plumb-geometry vs PoseLib vs OpenCV solvePnPRansac.

Runs the Rust bench (which generates the problems and writes problems.json/.bin and
plumb.json), then solves exactly the same problems with PoseLib (`pip install poselib`) and
OpenCV (`pip install opencv-python-headless`) and prints one table.

    python3 -m venv ~/.cache/plumb/venv-tools
    ~/.cache/plumb/venv-tools/bin/pip install poselib opencv-python-headless numpy
    ~/.cache/plumb/venv-tools/bin/python tools/pnp_bench_compare.py [--problems 20] [--repeats 3]

Every method gets the same inlier threshold (problems.json: threshold_px) and is timed the
same way: wall time of the solve call, fastest of `--repeats` runs per problem, median over
the problems of a setting. A problem counts as solved when the pose is within
success_rot_deg / success_trans_m of the ground truth; median errors count failures as
infinitely wrong ("-" when half or more failed). Tools only: the product never runs Python.
"""

import argparse
import hashlib
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def cache_dir() -> Path:
    return Path(os.environ.get("PLUMB_CACHE", Path.home() / ".cache" / "plumb"))


def quat_to_rot(qx, qy, qz, qw):
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    x, y, z, w = qx / n, qy / n, qz / n, qw / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rot_err_deg(r_a, r_b):
    c = (np.trace(r_a.T @ r_b) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def load(dirpath: Path):
    meta = json.loads((dirpath / "problems.json").read_text())
    vals = np.fromfile(dirpath / "problems.bin", dtype="<f8")
    problems = []
    for e in meta["problems"]:
        rows = vals[e["offset"] : e["offset"] + 5 * e["n"]].reshape(e["n"], 5)
        t = np.array(e["gt_pose_wc_tum"][:3])
        r_wc = quat_to_rot(*e["gt_pose_wc_tum"][3:])
        problems.append(
            {
                "setting": e["setting"],
                "px": np.ascontiguousarray(rows[:, :2]),
                "xw": np.ascontiguousarray(rows[:, 2:]),
                "r_wc": r_wc,
                "c_w": t,
            }
        )
    return meta, problems


def intrinsics(s):
    return s["fx"], s["fx"], (s["width"] - 1) / 2.0, (s["height"] - 1) / 2.0


def errors_from_cw(r_cw, t_cw, p):
    """Errors of a world-to-camera estimate against the camera-to-world ground truth."""
    r_wc = r_cw.T
    c = -r_wc @ t_cw
    return rot_err_deg(r_wc, p["r_wc"]), float(np.linalg.norm(c - p["c_w"]))


def solve_poselib(meta, problems, repeats, ransac_extra, name):
    import poselib

    out = []
    for p in problems:
        s = meta["settings"][p["setting"]]
        fx, fy, cx, cy = intrinsics(s)
        cam = {"model": "PINHOLE", "width": s["width"], "height": s["height"], "params": [fx, fy, cx, cy]}
        ropt = {"max_reproj_error": meta["threshold_px"], **ransac_extra}
        best = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            pose, info = poselib.estimate_absolute_pose(p["px"], p["xw"], cam, ropt, {})
            best = min(best, (time.perf_counter() - t0) * 1e3)
        ok = info.get("num_inliers", 0) > 3
        err = errors_from_cw(np.asarray(pose.R), np.asarray(pose.t), p) if ok else None
        out.append((err, best))
    return name, out


def solve_opencv(meta, problems, repeats, iterations):
    import cv2

    cv2.setNumThreads(1)
    out = []
    for p in problems:
        s = meta["settings"][p["setting"]]
        fx, fy, cx, cy = intrinsics(s)
        k = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        best = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            ok, rvec, tvec, inl = cv2.solvePnPRansac(
                p["xw"], p["px"], k, None,
                iterationsCount=iterations,
                reprojectionError=meta["threshold_px"],
                confidence=0.9999,
            )
            best = min(best, (time.perf_counter() - t0) * 1e3)
        err = None
        if ok:
            r_cw, _ = cv2.Rodrigues(rvec)
            err = errors_from_cw(r_cw, tvec.reshape(3), p)
        out.append((err, best))
    return "opencv", out


def median_with_failures(values):
    v = sorted(math.inf if x is None else x for x in values)
    if not v:
        return None
    n = len(v)
    m = v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])
    return m if math.isfinite(m) else None


def summarise(meta, problems, results):
    per = [[] for _ in meta["settings"]]
    for p, r in zip(problems, results):
        per[p["setting"]].append(r)
    rows = []
    for rs in per:
        ok = sum(1 for e, _ in rs if e and e[0] <= meta["success_rot_deg"] and e[1] <= meta["success_trans_m"])
        rows.append(
            {
                "success_rate": ok / max(len(rs), 1),
                "median_rot_deg": median_with_failures([e[0] if e else None for e, _ in rs]),
                "median_trans_m": median_with_failures([e[1] if e else None for e, _ in rs]),
                "median_time_ms": float(np.median([t for _, t in rs])) if rs else math.nan,
                "rot_deg": [e[0] if e else None for e, _ in rs],
                "trans_m": [e[1] if e else None for e, _ in rs],
            }
        )
    return rows


def fmt(v, spec):
    return "-" if v is None else format(v, spec)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", type=Path, default=cache_dir() / "pnp_bench")
    ap.add_argument("--problems", type=int, default=20, help="problems per setting")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--no-rust", action="store_true", help="reuse the problem files and plumb.json in --dir")
    ap.add_argument("--no-opencv", action="store_true")
    ap.add_argument(
        "--reuse-baselines", action="store_true",
        help="take PoseLib/OpenCV summaries from DIR/compare.json (same problem file) instead of re-solving",
    )
    ap.add_argument("--opencv-iterations", type=int, default=10000)
    ap.add_argument("--opencv-repeats", type=int, default=1, help="OpenCV takes seconds per solve at high outlier ratios")
    args = ap.parse_args()

    repo = Path(__file__).resolve().parent.parent
    if not args.no_rust:
        cmd = [
            "cargo", "run", "--release", "--quiet", "-p", "plumb-geometry", "--example", "pnp_bench", "--",
            "--out", str(args.dir), "--problems", str(args.problems), "--repeats", str(args.repeats),
            "--seed", str(args.seed),
        ]
        print("+", " ".join(cmd), file=sys.stderr)
        subprocess.run(cmd, cwd=repo, check=True, stdout=subprocess.DEVNULL)
    meta, problems = load(args.dir)
    plumb = json.loads((args.dir / "plumb.json").read_text())

    methods = {"plumb": plumb["settings"]}
    digest = hashlib.sha256((args.dir / "problems.bin").read_bytes()).hexdigest()
    if args.reuse_baselines:
        old = json.loads((args.dir / "compare.json").read_text())
        if old.get("problems_sha256") != digest:
            sys.exit("compare.json was made for other problems; run without --reuse-baselines")
        for m, rows in old["methods"].items():
            if m != "plumb":
                methods[m] = rows
    else:
        solve_baselines(args, meta, problems, methods)
    report(args, meta, methods, digest)


def solve_baselines(args, meta, problems, methods):
    print("solving with PoseLib (defaults) ...", file=sys.stderr)
    name, res = solve_poselib(meta, problems, args.repeats, {}, "poselib")
    methods[name] = summarise(meta, problems, res)
    # Same stopping rule as plumb's defaults, to separate algorithm from iteration policy.
    print("solving with PoseLib (plumb's stopping rule) ...", file=sys.stderr)
    name, res = solve_poselib(
        meta, problems, args.repeats, {"min_iterations": 50, "dyn_num_trials_mult": 1.0}, "poselib_matched"
    )
    methods[name] = summarise(meta, problems, res)
    if not args.no_opencv:
        print("solving with OpenCV ...", file=sys.stderr)
        name, res = solve_opencv(meta, problems, args.opencv_repeats, args.opencv_iterations)
        methods[name] = summarise(meta, problems, res)


def report(args, meta, methods, digest):
    names = list(methods)
    header = (
        f"{'camera':>9} {'n':>5} {'out':>4} {'noise':>5} | "
        + " ".join(f"{'succ ' + m[:7]:>12}" for m in names)
        + " | " + " ".join(f"{'rot° ' + m[:7]:>12}" for m in names)
        + " | " + " ".join(f"{'cm ' + m[:7]:>10}" for m in names)
        + " | " + " ".join(f"{'ms ' + m[:7]:>10}" for m in names)
        + f" | {'t/PL':>5}"
    )
    print(header)
    print("-" * len(header))
    worse_acc, slow = [], []
    for k, s in enumerate(meta["settings"]):
        cols = [methods[m][k] for m in names]
        pl, me = methods["poselib"][k], methods["plumb"][k]
        ratio = me["median_time_ms"] / pl["median_time_ms"]
        line = (
            f"{s['camera']:>9} {s['points']:>5} {s['outlier_ratio']:>4.2f} {s['noise_px']:>5.1f} | "
            + " ".join(f"{c['success_rate']:>12.2f}" for c in cols)
            + " | " + " ".join(f"{fmt(c['median_rot_deg'], '.4f'):>12}" for c in cols)
            + " | " + " ".join(f"{fmt(None if c['median_trans_m'] is None else 100 * c['median_trans_m'], '.3f'):>10}" for c in cols)
            + " | " + " ".join(f"{c['median_time_ms']:>10.3f}" for c in cols)
            + f" | {ratio:>5.2f}"
        )
        print(line)
        if me["success_rate"] < pl["success_rate"]:
            worse_acc.append((k, "success"))
        for key in ("median_rot_deg", "median_trans_m"):
            a, b = me[key], pl[key]
            if b is not None and (a is None or a > b):
                worse_acc.append((k, key))
        if ratio > 1.5:
            slow.append(k)
    n = len(meta["settings"])
    print()
    total = {m: sum(methods[m][k]["median_time_ms"] for k in range(n)) for m in names}
    print("sum of per-setting median times (ms): " + ", ".join(f"{m} {t:.1f}" for m, t in total.items()))
    print(f"settings where plumb is slower than 1.5x PoseLib: {len(slow)} of {n}")
    print(f"setting/metric pairs where plumb is less accurate than PoseLib: {len(worse_acc)} of {3 * n}")
    for k, what in worse_acc:
        s = meta["settings"][k]
        a, b = methods["plumb"][k], methods["poselib"][k]
        key = "success_rate" if what == "success" else what
        print(f"  {s['camera']} n={s['points']} out={s['outlier_ratio']} noise={s['noise_px']}: {key} plumb {a[key]} vs poselib {b[key]}")
    # Paired view: per problem, how often plumb's rotation error is at most PoseLib's.
    pairs = [
        (x, y)
        for k in range(n)
        for x, y in zip(methods["plumb"][k]["rot_deg"], methods["poselib"][k].get("rot_deg", []))
        if x is not None and y is not None
    ]
    if pairs:
        le = sum(1 for x, y in pairs if x <= y) / len(pairs)
        print(f"per-problem rotation error plumb <= poselib: {100 * le:.1f} % of {len(pairs)} problems")
    # Per-problem errors are kept so a later --reuse-baselines run can still pair problems.
    keep = ("success_rate", "median_rot_deg", "median_trans_m", "median_time_ms", "rot_deg", "trans_m")
    out = {"problems_sha256": digest,
           "meta": {k: meta[k] for k in ("threshold_px", "success_rot_deg", "success_trans_m")}, "settings": meta["settings"],
           "methods": {m: [{k: r[k] for k in keep if k in r} for r in methods[m]] for m in names}}
    (args.dir / "compare.json").write_text(json.dumps(out, indent=1))
    print(f"wrote {args.dir / 'compare.json'}")


if __name__ == "__main__":
    main()
