#!/usr/bin/env python3
"""The checks behind shared/hgvl/README.md "Coarser tries": why HGVL misses frames on a hall,
and whether shrinking the query would find them. Needs Pillow (`pip install pillow`).

    tools/hgvl_scale_probe.py misses R.json MAPPING QUERY
        each frame a `plumb-run replay --method hgvl` report has no pose for: how many mapping
        keyframes lie within 3 m and 45 deg of its ground truth, how many of them retrieval
        offered, the closest one, the frame's median sensor depth, and the failure
    tools/hgvl_scale_probe.py shrink QUERY OUT FACTOR
        a copy of the dataset QUERY with every colour image shrunk by FACTOR and the intrinsics
        scaled to match (poses and dataset.toml copied, no depth): replay it to see what a
        coarser query finds, outside the product
"""
import json
import math
import os
import shutil
import sys

from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from work_poses_eval import read_pose  # noqa: E402  (pose.txt -> (R, t))


def forward(r):
    return (r[0][2], r[1][2], r[2][2])


def angle_deg(a, b):
    return math.degrees(math.acos(max(-1.0, min(1.0, sum(x * y for x, y in zip(forward(a), forward(b)))))))


def median_depth_m(path, units_per_metre=1000.0):
    if not os.path.exists(path):
        return None
    im = Image.open(path)
    pixels = im.get_flattened_data() if hasattr(im, "get_flattened_data") else im.getdata()
    values = sorted(v for v in pixels if v > 0)
    return values[len(values) // 2] / units_per_metre if values else None


def misses(report, mapping, query):
    names = [line.split()[0] for line in open(os.path.join(mapping, "timestamps.txt")) if line.strip()]
    keyframes = {n: read_pose(os.path.join(mapping, f"{n}.pose.txt")) for n in names}
    for f in json.load(open(report))["frames"]:
        if f["localized"]:
            continue
        r, t = read_pose(os.path.join(query, f"{f['name']}.pose.txt"))
        near = [(angle_deg(r, r2), math.dist(t, t2), n) for n, (r2, t2) in keyframes.items()]
        close = [x for x in near if x[1] < 3.0 and x[0] < 45.0]
        offered = {c["name"] for c in (f.get("details") or {}).get("candidates") or []}
        best = min(near, key=lambda x: x[0] + 20.0 * x[1])
        depth = median_depth_m(os.path.join(query, f"{f['name']}.depth.png"))
        depth_text = "-" if depth is None else f"{depth:.2f} m"
        print(
            f"{f['name']}: {len(close)} keyframes within 3 m / 45 deg, {sum(n in offered for *_, n in close)} offered; "
            f"closest {best[2]} {best[1]:.1f} m / {best[0]:.0f} deg; median depth {depth_text}; {f['failure']}"
        )


def shrink(src, dst, factor):
    os.makedirs(dst, exist_ok=True)
    k = [[float(v) for v in line.split()] for line in open(os.path.join(src, "camera-intrinsics.txt")) if line.strip()]
    size = None
    for name in sorted(os.listdir(src)):
        if name.endswith(".color.png"):
            im = Image.open(os.path.join(src, name))
            size = (round(im.width * factor), round(im.height * factor))
            im.resize(size, Image.LANCZOS).save(os.path.join(dst, name))
        elif name.endswith(".pose.txt") or name in ("timestamps.txt", "dataset.toml"):
            shutil.copy(os.path.join(src, name), os.path.join(dst, name))
    if size is None:
        sys.exit(f"{src}: no colour images")
    # Pixel centres: c' + 0.5 = (c + 0.5) * factor.
    with open(os.path.join(dst, "camera-intrinsics.txt"), "w") as f:
        f.write(f"{k[0][0] * factor} 0 {(k[0][2] + 0.5) * factor - 0.5}\n0 {k[1][1] * factor} {(k[1][2] + 0.5) * factor - 0.5}\n0 0 1\n")


def main(argv):
    if len(argv) == 5 and argv[1] == "misses":
        misses(*argv[2:])
    elif len(argv) == 5 and argv[1] == "shrink":
        shrink(argv[2], argv[3], float(argv[4]))
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main(sys.argv)
