#!/usr/bin/env python3
"""Precision fixes at planned working locations, with and without `plumb-build build --work-poses`
(issue 16, deliverable 7).

A robot is sent to planned poses and asks for a fix there. This tool takes every STRIDE-th
frame of a query run as a planned working location, moves it by a deterministic approach error
(default 0.15 m sideways, 8 deg of yaw: the planned pose is not where the robot stops), writes
those poses as a --work-poses file, and makes a query subset of the frames whose ground truth
lies within RADIUS metres and ANGLE degrees of a planned pose (where the fixes are asked for).
Then, for each build config given, it builds a bundle without and with --work-poses and replays
HGVL on the subset, and prints one table: recall at the paper's fine thresholds, localised
share, wrong poses, renders accepted and how many inliers came from renders.

    tools/work_poses_eval.py --mapping hall/mapping --query hall/query --out wp \\
        --config trained.toml [--config other.toml] [--renders-per-keyframe 1]

Only the Python standard library; the binaries are the release builds (make build).
"""

import argparse
import json
import math
import os
import subprocess
import sys


def read_pose(path):
    """4x4 camera-to-world pose.txt -> (R rows, t)."""
    rows = [[float(v) for v in line.split()] for line in open(path) if line.strip()]
    return [r[:3] for r in rows[:3]], [rows[0][3], rows[1][3], rows[2][3]]


def quat_of(R):
    """Rotation matrix -> (qx, qy, qz, qw)."""
    t = R[0][0] + R[1][1] + R[2][2]
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        return ((R[2][1] - R[1][2]) / s, (R[0][2] - R[2][0]) / s, (R[1][0] - R[0][1]) / s, 0.25 * s)
    i = max(range(3), key=lambda k: R[k][k])
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(1.0 + R[i][i] - R[j][j] - R[k][k]) * 2
    q = [0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (R[j][i] + R[i][j]) / s
    q[k] = (R[k][i] + R[i][k]) / s
    return (q[0], q[1], q[2], (R[k][j] - R[j][k]) / s)


def matmul(A, B):
    return [[sum(A[r][m] * B[m][c] for m in range(3)) for c in range(3)] for r in range(3)]


def rot_about(axis, deg):
    x, y, z = axis
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    C = 1 - c
    return [[c + x * x * C, x * y * C - z * s, x * z * C + y * s], [y * x * C + z * s, c + y * y * C, y * z * C - x * s], [z * x * C - y * s, z * y * C + x * s, c + z * z * C]]


def angle_between(Ra, Rb):
    """Rotation angle of Ra^T Rb in degrees."""
    tr = sum(Ra[m][c] * Rb[m][c] for m in range(3) for c in range(3))
    return math.degrees(math.acos(max(-1.0, min(1.0, (tr - 1) / 2))))


def run(cmd, log):
    with open(log, "w") as f:
        r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT)
    if r.returncode != 0:
        sys.exit(f"work_poses_eval: {' '.join(cmd)} failed ({r.returncode}); see {log}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mapping", required=True)
    ap.add_argument("--query", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--config", action="append", default=[], help="build config (TOML); repeat to compare several")
    ap.add_argument("--renders-per-keyframe", type=int, default=1)
    ap.add_argument("--stride", type=int, default=30, help="every n-th query frame is a planned working location")
    ap.add_argument("--offset-m", type=float, default=0.15, help="approach error: sideways offset of the planned pose")
    ap.add_argument("--yaw-deg", type=float, default=8.0, help="approach error: yaw of the planned pose")
    ap.add_argument("--radius", type=float, default=0.5, help="fixes asked within this distance of a planned pose")
    ap.add_argument("--angle", type=float, default=30.0, help="and within this rotation of it")
    ap.add_argument("--bin", default=os.path.join(os.environ.get("CARGO_TARGET_DIR", "target"), "release"))
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    frames = sorted(f[: -len(".pose.txt")] for f in os.listdir(a.query) if f.endswith(".pose.txt"))
    poses = {f: read_pose(os.path.join(a.query, f + ".pose.txt")) for f in frames}

    # Planned poses: every stride-th frame, moved sideways and turned (alternating sides).
    work = []
    for n, name in enumerate(frames[a.stride // 2 :: a.stride]):
        R, t = poses[name]
        up = [-R[0][1], -R[1][1], -R[2][1]]  # the camera's -y axis (upright cameras)
        right = [R[0][0], R[1][0], R[2][0]]
        side = 1 if n % 2 == 0 else -1
        t = [t[i] + side * a.offset_m * right[i] for i in range(3)]
        R = matmul(rot_about(up, side * a.yaw_deg), R)
        work.append((f"wp{n:02d}-{name}", R, t))
    wp_file = os.path.join(a.out, "work-poses.txt")
    with open(wp_file, "w") as f:
        f.write(f"# tools/work_poses_eval.py: every {a.stride}th frame of {a.query}, {a.offset_m} m / {a.yaw_deg} deg off\n")
        for name, R, t in work:
            f.write(name + " " + " ".join(f"{v:.9f}" for v in (*t, *quat_of(R))) + "\n")

    # The fixes asked for near them: a query subset (links to the query run's files).
    subset = os.path.join(a.out, "query-near-work-poses")
    os.makedirs(subset, exist_ok=True)
    near = [f for f in frames if any(math.dist(poses[f][1], t) <= a.radius and angle_between(poses[f][0], R) <= a.angle for _, R, t in work)]
    for f in os.listdir(subset):
        os.unlink(os.path.join(subset, f))
    for f in ("dataset.toml", "camera-intrinsics.txt"):
        os.symlink(os.path.abspath(os.path.join(a.query, f)), os.path.join(subset, f))
    with open(os.path.join(a.query, "timestamps.txt")) as src, open(os.path.join(subset, "timestamps.txt"), "w") as dst:
        keep = set(near)
        dst.writelines(line for line in src if line.split() and line.split()[0] in keep)
    for f in near:
        for ext in (".color.png", ".depth.png", ".pose.txt"):
            if os.path.exists(os.path.join(a.query, f + ext)):
                os.symlink(os.path.abspath(os.path.join(a.query, f + ext)), os.path.join(subset, f + ext))
    print(f"{len(work)} planned poses ({wp_file}); {len(near)} query frames near them ({subset})", flush=True)

    rows = []
    for cfg in a.config:
        tag = os.path.splitext(os.path.basename(cfg))[0]
        for with_work in (False, True):
            label = f"{tag} {'+ work poses' if with_work else 'without'}"
            bundle = os.path.join(a.out, f"{tag}-{'work' if with_work else 'base'}.plumb")
            build = [os.path.join(a.bin, "plumb-build"), "build", "--dataset", a.mapping, "--config", cfg, "--renders-per-keyframe", str(a.renders_per_keyframe), "--out", bundle, "--report", bundle + ".build.json"]
            if with_work:
                build += ["--work-poses", wp_file]
            print(f"build {label}", flush=True)
            run(build, bundle + ".build.log")
            report = bundle + ".replay.json"
            print(f"replay {label}", flush=True)
            run([os.path.join(a.bin, "plumb-run"), "replay", "--bundle", bundle, "--sequence", subset, "--method", "hgvl", "--report", report, "--quiet"], bundle + ".replay.log")
            b, r = json.load(open(bundle + ".build.json")), json.load(open(report))
            frames_r = [f for f in r["frames"] if f["details"]]
            inl = sum(f["details"]["inliers"] for f in frames_r)
            rinl = sum(f["details"]["render_inliers"] for f in frames_r)
            rows.append((label, r["recall"]["0.5deg_0.02m"], r["recall"]["1.5deg_0.05m"], 100 * r["localized"] / max(r["queries"], 1), r["wrong_poses"], b["renders_accepted"], b.get("work_pose_renders_accepted", 0), 100 * rinl / max(inl, 1), r["latency_ms"]["p50"]))
    print(f"\nHGVL on {len(near)} query frames within {a.radius} m / {a.angle} deg of {len(work)} planned poses ({a.query})")
    print("| bundle | 0.5°/2 cm | 1.5°/5 cm | localised % | wrong | renders accepted (around work poses) | inliers from renders % | p50 ms |")
    print("|---|---|---|---|---|---|---|---|")
    for label, f, m, loc, wrong, acc, wacc, share, p50 in rows:
        print(f"| {label} | {f:.1f} | {m:.1f} | {loc:.1f} | {wrong} | {acc} ({wacc}) | {share:.1f} | {p50:.0f} |")
    json.dump({"work_poses": wp_file, "queries": near, "rows": rows}, open(os.path.join(a.out, "work-poses-eval.json"), "w"), indent=1)


if __name__ == "__main__":
    main()
