#!/usr/bin/env python3
"""How well the map's renders match the real frames: the question behind "renders do not help".

For a dataset folder with mapping/ and query/ (a `plumb-build synth` hall, or any dataset whose
query run has poses), this builds the Gaussians with a builder config (`plumb-build build
--renders-per-keyframe 0`, so only the Gaussians and keyframes stages run), renders them at the
ground-truth poses of a few query frames and keyframes (`plumb-build render`), and counts the
ALIKED + LightGlue matches between each frame and the render at its own pose (`plumb-build
match --max-keypoints 1024`). A render that looks like the frame it stands for matches as well
as a neighbouring keyframe does; one that does not is useless as a reference view.

    tools/render_fidelity.py --dataset H16 --config configs/sharp-init.toml
    tools/render_fidelity.py --dataset H16 --config plain.toml --json out.json

`--config` is a builder config (a file of `[init]` lines is enough; `[scr] enabled = false` is
added for speed). The poses are evenly spread: `--queries` query frames and `--keyframes`
keyframes (defaults 8 and 4). Standard library only; needs `plumb-build` on PATH or --bin.
"""
import argparse
import glob
import json
import os
import re
import struct
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from work_poses_eval import quat_of, read_pose  # noqa: E402  (the same pose.txt reading)


def png_size(path):
    with open(path, "rb") as f:
        head = f.read(24)
    if head[:8] != b"\x89PNG\r\n\x1a\n":
        sys.exit(f"{path}: not a PNG")
    return struct.unpack(">II", head[16:24])


def spread(n, count, margin):
    """`count` positions evenly from `margin` to `n - margin`, truncated (numpy.linspace(...).astype(int))."""
    lo, hi = margin, n - margin
    if count <= 1:
        return [lo] if count == 1 else []
    return sorted({int(lo + (hi - lo) * i / (count - 1)) for i in range(count)})


def run(cmd):
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{p.stderr.strip()}")
    return p.stdout + p.stderr


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", required=True, help="folder with mapping/ and query/")
    ap.add_argument("--config", required=True, help="builder config ([init] lines are enough)")
    ap.add_argument("--queries", type=int, default=8)
    ap.add_argument("--keyframes", type=int, default=4)
    ap.add_argument("--bin", default="plumb-build", help="the plumb-build binary")
    ap.add_argument("--json", help="write the per-pose matches here")
    a = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        cfg = os.path.join(tmp, "build.toml")
        text = open(a.config).read()
        if not re.search(r"^\[scr\]", text, re.M):
            text += "\n[scr]\nenabled = false\n"
        open(cfg, "w").write(text)
        bundle = os.path.join(tmp, "g.plumb")
        build = [a.bin, "build", "--dataset", os.path.join(a.dataset, "mapping"), "--renders-per-keyframe", "0", "--out", bundle, "--config", cfg]
        first = run(build)
        init = re.search(r"gaussians: (\d+) initialised .*", first)
        # The second run finds the Gaussians in the build cache and says where.
        cached = re.search(r"gaussians: \d+ from the cache \((.*)\)", run(build))
        if not cached:
            sys.exit("could not find the Gaussians in the build cache")
        ply = cached.group(1)

        poses, frames = [], {}
        for tag, sub, count, margin in (("q", "query", a.queries, 5), ("k", "mapping", a.keyframes, 10)):
            files = sorted(glob.glob(os.path.join(a.dataset, sub, "frame-*.pose.txt")))
            margin = min(margin, max(len(files) // 4, 0))
            for i in spread(len(files), count, margin):
                rotation, t = read_pose(files[i])
                q = quat_of(rotation)
                stem = files[i][: -len(".pose.txt")]
                name = f"{tag}{int(stem.rsplit('-', 1)[1])}"
                poses.append(f"{name} {t[0]} {t[1]} {t[2]} {q[0]} {q[1]} {q[2]} {q[3]}")
                frames[name] = stem + ".color.png"
        pose_file = os.path.join(tmp, "poses.txt")
        open(pose_file, "w").write("\n".join(poses) + "\n")
        width, height = png_size(next(iter(frames.values())))
        intrinsics = os.path.join(a.dataset, "query", "camera-intrinsics.txt")
        out = os.path.join(tmp, "renders")
        run([a.bin, "render", "--gaussians", ply, "--poses", pose_file, "--intrinsics", intrinsics, "--width", str(width), "--height", str(height), "--out", out])

        matches = {}
        for name, image in frames.items():
            line = run([a.bin, "match", image, os.path.join(out, f"{name}.color.png"), "--max-keypoints", "1024"]).strip().splitlines()[-1]
            matches[name] = int(line.split()[0])
    sums = {kind: sum(v for k, v in matches.items() if k.startswith(kind[0])) for kind in ("queries", "keyframes")}
    print(f"{init.group(0) if init else 'gaussians from the cache'}")
    print(f"matches frame vs render at its pose: queries {sums['queries']}, keyframes {sums['keyframes']} | " + " ".join(f"{k}:{v}" for k, v in matches.items()))
    if a.json:
        json.dump({"config": a.config, "dataset": a.dataset, "gaussians": init.group(0) if init else None, "matches": matches, **sums}, open(a.json, "w"), indent=1)


if __name__ == "__main__":
    main()
