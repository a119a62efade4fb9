#!/usr/bin/env python3
"""Writes a COLMAP text model as a Bundle Adjustment in the Large problem, its poses
and points perturbed, so that bundle adjusters can be timed on a real model's
structure (`parallax bundle-adjust --bal OUT.txt`). Each image becomes a BAL camera
with its own focal and k1 = k2 = 0; the principal point is taken off the pixels.
Perturbation: rotations 0.05 deg, translations and points 0.002 (model units),
focal 0.3 %.

Usage: colmap_to_bal.py MODEL_DIR OUT.txt [--seed 1]
"""
import argparse
import numpy as np

from synthetic_bal import rotation_vector


def rotation_of_quaternion(q):
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("model")
    ap.add_argument("out")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    cameras = {}
    for line in open(f"{a.model}/cameras.txt"):
        if line.startswith("#") or not line.strip():
            continue
        t = line.split()
        # The first three parameters of COLMAP's pinhole-like models: f (or fx), cx, cy
        # for SIMPLE_* models, fx, fy, cx, cy otherwise.
        p = [float(x) for x in t[4:]]
        f, cx, cy = (p[0], p[1], p[2]) if t[1].startswith("SIMPLE") else (p[0], p[2], p[3])
        cameras[int(t[0])] = (f, cx, cy)
    lines = [l for l in open(f"{a.model}/images.txt") if not l.startswith("#")]
    images, observations = [], []
    for k in range(0, len(lines) - 1, 2):
        t = lines[k].split()
        if not t:
            continue
        R = rotation_of_quaternion([float(x) for x in t[1:5]])
        tv = np.array([float(x) for x in t[5:8]])
        index = len(images)
        images.append((R, tv, int(t[8])))
        pts = lines[k + 1].split()
        for j in range(0, len(pts), 3):
            pid = int(pts[j + 2])
            if pid >= 0:
                observations.append((index, pid, float(pts[j]), float(pts[j + 1])))
    points = {}
    for line in open(f"{a.model}/points3D.txt"):
        if line.startswith("#") or not line.strip():
            continue
        t = line.split()
        points[int(t[0])] = np.array([float(x) for x in t[1:4]])
    index_of = {p: j for j, p in enumerate(sorted(points))}
    # BAL cameras look down -z with y up: a rotation by pi about x.
    flip = np.diag([1.0, -1.0, -1.0])
    out = [f"{len(images)} {len(points)} {len(observations)}"]
    for i, pid, u, v in sorted(observations, key=lambda o: (index_of[o[1]], o[0])):
        _, cx, cy = cameras[images[i][2]]
        out.append(f"{i} {index_of[pid]} {u - cx:.6f} {-(v - cy):.6f}")
    for R, tv, cid in images:
        w = rotation_vector(flip @ R) + rng.normal(0, 0.0009, 3)
        t = flip @ tv + rng.normal(0, 0.002, 3)
        f = cameras[cid][0] * (1 + rng.normal(0, 0.003))
        out.extend(f"{x:.12g}" for x in [*w, *t, f, 0.0, 0.0])
    for p in sorted(points):
        out.extend(f"{x:.12g}" for x in points[p] + rng.normal(0, 0.002, 3))
    with open(a.out, "w") as fh:
        fh.write("\n".join(out) + "\n")
    print(f"{a.out}: {len(images)} cameras, {len(points)} points, {len(observations)} observations")


if __name__ == "__main__":
    main()
