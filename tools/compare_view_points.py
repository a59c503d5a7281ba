#!/usr/bin/env python3
"""Compares the 3D points of two builds' cached keyframe views (plumb-build's build cache,
`keyframes-*` or `depth-fusion-*` folders) keypoint by keypoint, against a reference build of
the same images with noise-free depth (a synthetic hall generated with `[depth] sigma_at_1m = 0`).

    tools/compare_view_points.py REFERENCE_DIR DIR [DIR ...]

Keypoints are paired by view name and pixel position (same images, same ALIKED). Prints, per
folder, the error of the points along the viewing ray binned by depth: median and RMS (mm).
"""
import glob, os, struct, sys, math

HEADER = struct.Struct("<4sIII7d6Q")
RECORD = struct.Struct("<fffI3fI")


def read_view(path):
    b = open(path, "rb").read()
    magic, status, count, dim, *rest = HEADER.unpack_from(b, 0)
    assert magic == b"PBV1", path
    pose = rest[:7]
    kps = {}
    for i in range(count):
        x, y, score, flags, px, py, pz, _ = RECORD.unpack_from(b, HEADER.size + i * RECORD.size)
        kps[(round(x, 2), round(y, 2))] = (px, py, pz)
    return pose, kps


def main():
    ref_dir, dirs = sys.argv[1], sys.argv[2:]
    ref = {os.path.basename(p): read_view(p) for p in glob.glob(os.path.join(ref_dir, "*.view"))}
    bins = [0, 2, 4, 6, 8, 100]
    for d in dirs:
        errs = {b: [] for b in bins[:-1]}
        for p in glob.glob(os.path.join(d, "*.view")):
            name = os.path.basename(p)
            if name not in ref:
                continue
            pose, kps = read_view(p)
            c = pose[:3]
            for key, pt in kps.items():
                r = ref[name][1].get(key)
                if r is None:
                    continue
                dist_ref = math.dist(r, c)
                dist = math.dist(pt, c)
                for lo, hi in zip(bins, bins[1:]):
                    if lo <= dist_ref < hi:
                        errs[lo].append(abs(dist - dist_ref) * 1e3)
        print(d)
        for lo, hi in zip(bins, bins[1:]):
            e = sorted(errs[lo])
            if e:
                rms = math.sqrt(sum(v * v for v in e) / len(e))
                print(f"  range {lo:>3}-{hi:<3} m: {len(e):6d} keypoints, median {e[len(e)//2]:7.1f} mm, rms {rms:7.1f} mm")


if __name__ == "__main__":
    main()
