#!/usr/bin/env python3
"""Writes a downscaled copy of a Strecha-layout set (images/, K.txt, gt/*.camera) for
benchmarks at resolutions between the shared full and quarter ones, e.g. the half
resolution at which issue 5 quotes COLMAP on entry-P10.

Images are reduced by an integer factor with OpenCV's area filter (for a factor of 2,
the 2x2 box average); K is scaled about the pixel-centre convention the .camera files
use (a pixel's centre at integer coordinates): fx' = fx / s, cx' = (cx + 0.5) / s - 0.5,
as ../shared/data/strecha-quarter was made. Camera poses are unchanged.

Usage: bench/.venv/bin/python bench/downscale_strecha.py ../shared/data/strecha/fountain-P11 /tmp/fountain-half [--factor 2]
"""
import argparse, os
import cv2
import numpy as np


def scale_k(k, s):
    k = np.array(k, dtype=float)
    k[0, 0] /= s
    k[1, 1] /= s
    k[0, 1] /= s
    k[0, 2] = (k[0, 2] + 0.5) / s - 0.5
    k[1, 2] = (k[1, 2] + 0.5) / s - 0.5
    return k


def fmt_rows(m):
    return "".join(" ".join(f"{v:.10g}" for v in row) + " \n" for row in m)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("src")
    ap.add_argument("out")
    ap.add_argument("--factor", type=int, default=2)
    a = ap.parse_args()
    s = a.factor
    os.makedirs(os.path.join(a.out, "images"), exist_ok=True)
    os.makedirs(os.path.join(a.out, "gt"), exist_ok=True)
    names = sorted(n for n in os.listdir(os.path.join(a.src, "images")) if n.lower().endswith((".jpg", ".png")))
    for n in names:
        img = cv2.imread(os.path.join(a.src, "images", n), cv2.IMREAD_COLOR)
        if img is None:
            raise SystemExit(f"{n}: not an image OpenCV can read")
        h, w = img.shape[:2]
        small = cv2.resize(img, (w // s, h // s), interpolation=cv2.INTER_AREA)
        cv2.imwrite(os.path.join(a.out, "images", n), small, [cv2.IMWRITE_JPEG_QUALITY, 98])
        rows = open(os.path.join(a.src, "gt", n + ".camera")).read().split("\n")
        vals = [r.split() for r in rows if r.strip()]
        k = scale_k([[float(v) for v in r] for r in vals[0:3]], s)
        rest = "".join(" ".join(r) + " \n" for r in vals[3:8])
        size = f"{w // s} {h // s}"
        with open(os.path.join(a.out, "gt", n + ".camera"), "w") as f:
            f.write(fmt_rows(k) + rest + size)
    kfile = os.path.join(a.src, "K.txt")
    if os.path.exists(kfile):
        k = np.loadtxt(kfile)
        with open(os.path.join(a.out, "K.txt"), "w") as f:
            f.write(fmt_rows(scale_k(k, s)))
    print(f"{len(names)} images, factor {s}: {a.out}")


if __name__ == "__main__":
    main()
