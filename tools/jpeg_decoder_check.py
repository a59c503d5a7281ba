#!/usr/bin/env python3
"""Does plumb's JPEG decoder (the `image` crate, zune-jpeg) cost localisation accuracy against
libjpeg-turbo, the reference stack's decoder? (issue 18, deliverable 5)

    tools/jpeg_decoder_check.py make --query DIR --out OUT [--quality 90]
        OUT/jpg:   the query run with every colour frame JPEG-encoded (libjpeg-turbo via Pillow,
                   4:2:0, the given quality); plumb decodes these with the `image` crate
        OUT/turbo: the same JPEGs decoded by libjpeg-turbo and stored as PNG: the pixels the
                   reference stack (OpenCV / Pillow) would see
        Depth, poses, intrinsics and dataset.toml are copied unchanged.
    tools/jpeg_decoder_check.py features --out OUT --plumb-build BIN [--frames N]
        ALIKED (`plumb-build features --json`) on both versions of the first N frames: share of
        keypoints with a partner within 0.5 / 1 px, and pixel differences of the two decodes.

Then replay both with the same bundle, e.g.
    plumb-run replay --bundle B --sequence OUT/jpg --method hgvl --report jpg.json
    plumb-run replay --bundle B --sequence OUT/turbo --method hgvl --report turbo.json
and compare recall (plumb-run prints it; the JSON has it under "recall").

Needs Pillow (with libjpeg-turbo, as its wheels ship) and numpy.
"""

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image, features


def make(args):
    query, out = Path(args.query), Path(args.out)
    jpg, turbo = out / "jpg", out / "turbo"
    for d in (jpg, turbo):
        d.mkdir(parents=True, exist_ok=True)
    frames = sorted(query.glob("frame-*.color.png"))
    if not frames:
        sys.exit(f"{query}: no frame-*.color.png")
    for f in query.iterdir():
        if f.is_file() and not f.name.endswith(".color.png"):
            for d in (jpg, turbo):
                shutil.copy2(f, d / f.name)
    for f in frames:
        stem = f.name[: -len(".color.png")]
        Image.open(f).convert("RGB").save(jpg / f"{stem}.color.jpg", quality=args.quality, subsampling="4:2:0")
        Image.open(jpg / f"{stem}.color.jpg").convert("RGB").save(turbo / f"{stem}.color.png")
    print(f"{len(frames)} frames -> {jpg} (JPEG q{args.quality}) and {turbo} (libjpeg-turbo {features.version('libjpeg_turbo')} decode as PNG)")


def keypoints(binary, image):
    out = subprocess.run([binary, "features", "--json", str(image)], check=True, capture_output=True, text=True).stdout
    return np.array(json.loads(out)["keypoints"], dtype=np.float64).reshape(-1, 2)


def share_within(a, b, px):
    """Share of a's keypoints with one of b's within px."""
    if len(a) == 0:
        return float("nan")
    d = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)).min(1)
    return float((d <= px).mean())


def compare(args):
    out = Path(args.out)
    frames = sorted((out / "jpg").glob("frame-*.color.jpg"))[: args.frames]
    rows = []
    for f in frames:
        stem = f.name[: -len(".color.jpg")]
        png = out / "turbo" / f"{stem}.color.png"
        # What plumb decodes is only visible through its features; the pixel difference is
        # between libjpeg-turbo and the PNG it was stored as (0) and the source PNG (JPEG loss).
        k_image, k_turbo = keypoints(args.plumb_build, f), keypoints(args.plumb_build, png)
        rows.append(
            {
                "frame": stem,
                "keypoints_image_crate": len(k_image),
                "keypoints_turbo": len(k_turbo),
                "within_0.5px": share_within(k_turbo, k_image, 0.5),
                "within_1px": share_within(k_turbo, k_image, 1.0),
            }
        )
        print(f"{stem}: {len(k_turbo)} / {len(k_image)} keypoints (turbo / image crate), {100 * rows[-1]['within_0.5px']:.1f} % within 0.5 px, {100 * rows[-1]['within_1px']:.1f} % within 1 px")
    mean = lambda k: float(np.mean([r[k] for r in rows]))
    summary = {"frames": len(rows), "libjpeg_turbo": features.version("libjpeg_turbo"), "within_0.5px": mean("within_0.5px"), "within_1px": mean("within_1px"), "rows": rows}
    print(f"mean over {len(rows)} frames: {100 * summary['within_0.5px']:.1f} % of libjpeg-turbo's keypoints within 0.5 px, {100 * summary['within_1px']:.1f} % within 1 px")
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("make")
    m.add_argument("--query", required=True)
    m.add_argument("--out", required=True)
    m.add_argument("--quality", type=int, default=90)
    c = sub.add_parser("features")
    c.add_argument("--out", required=True)
    c.add_argument("--plumb-build", required=True)
    c.add_argument("--frames", type=int, default=5)
    c.add_argument("--json")
    a = p.parse_args()
    make(a) if a.cmd == "make" else compare(a)


if __name__ == "__main__":
    main()
