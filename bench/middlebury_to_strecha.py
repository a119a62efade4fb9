#!/usr/bin/env python3
"""Lays out a Middlebury multi-view set (images + `*_par.txt`: name, K row-major,
world-to-camera R row-major, t) as a Strecha-style dataset folder that
bench/reconstruct_vs_colmap.py and ../shared/tools/eval_sfm.py read: `images/`
(symbolic links), `K.txt` (the first image's K) and `gt/NAME.camera` (K, zero
distortion, camera-to-world R, centre, width height).

Usage: middlebury_to_strecha.py ../shared/data/middlebury/templeSparseRing OUT_DIR [--size 640x480]
"""
import argparse, glob, os
import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("src")
    ap.add_argument("out")
    ap.add_argument("--size", default="640x480")
    a = ap.parse_args()
    w, h = a.size.split("x")
    par = glob.glob(os.path.join(a.src, "*_par.txt"))[0]
    os.makedirs(os.path.join(a.out, "images"), exist_ok=True)
    os.makedirs(os.path.join(a.out, "gt"), exist_ok=True)
    first = None
    for line in open(par).read().split("\n")[1:]:
        if not line.strip():
            continue
        v = line.split()
        name, x = v[0], np.array([float(t) for t in v[1:]])
        K, R, t = x[:9].reshape(3, 3), x[9:18].reshape(3, 3), x[18:21]
        first = K if first is None else first
        link = os.path.join(a.out, "images", name)
        if not os.path.exists(link):
            os.symlink(os.path.abspath(os.path.join(a.src, name)), link)
        with open(os.path.join(a.out, "gt", name + ".camera"), "w") as f:
            for r in K:
                f.write(" ".join(f"{q:.9g}" for q in r) + "\n")
            f.write("0 0 0\n")
            for r in R.T:
                f.write(" ".join(f"{q:.12g}" for q in r) + "\n")
            f.write(" ".join(f"{q:.12g}" for q in -R.T @ t) + f"\n{w} {h}\n")
    with open(os.path.join(a.out, "K.txt"), "w") as f:
        for r in first:
            f.write(" ".join(f"{q:.9g}" for q in r) + "\n")


if __name__ == "__main__":
    main()
