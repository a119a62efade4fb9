#!/usr/bin/env python3
"""Writes a synthetic Bundle Adjustment in the Large problem of any size: a camera
path along a long textured wall (like a street or corridor video), each point seen
by the cameras within view, so the reduced camera system is banded and sparse as in
real sequences. Observations get Gaussian noise; cameras and points start
perturbed from the truth.

Usage: synthetic_bal.py OUT.txt [--cameras 500] [--points-per-camera 100]
       [--noise 0.5] [--seed 1]
"""
import argparse
import numpy as np


def rodrigues(w):
    t = np.linalg.norm(w)
    if t < 1e-12:
        return np.eye(3)
    k = w / t
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--cameras", type=int, default=500)
    ap.add_argument("--points-per-camera", type=int, default=100)
    ap.add_argument("--noise", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    n = a.cameras
    f, half_w, half_h = 500.0, 400.0, 300.0
    # BAL cameras look down -z: x_cam = R X + t, p = -x_cam.xy / x_cam.z.
    cams = []
    for i in range(n):
        centre = np.array([1.0 * i, 0.3 * np.sin(0.05 * i), 0.2 * np.cos(0.07 * i)])
        R = rodrigues(rng.normal(0, 0.03, 3))
        cams.append((R, -R @ centre, f * (1 + rng.normal(0, 0.002)), -0.05, 0.01))
    pts = np.stack([
        rng.uniform(-5, n + 5, n * a.points_per_camera),
        rng.uniform(-4, 4, n * a.points_per_camera),
        -rng.uniform(4, 10, n * a.points_per_camera),
    ], axis=1)
    obs = []
    keep = []
    for j, X in enumerate(pts):
        lo, hi = max(0, int(X[0] - 12)), min(n, int(X[0] + 13))
        seen = []
        for i in range(lo, hi):
            R, t, fi, k1, k2 = cams[i]
            x = R @ X + t
            if x[2] > -1.0:
                continue
            p = -x[:2] / x[2]
            r2 = p @ p
            u = fi * (1 + k1 * r2 + k2 * r2 * r2) * p
            if abs(u[0]) < half_w and abs(u[1]) < half_h:
                seen.append((i, u + rng.normal(0, a.noise, 2)))
        if len(seen) >= 2:
            keep.append(j)
            obs.append(seen)
    pts = pts[keep]
    lines = [f"{n} {len(pts)} {sum(len(s) for s in obs)}"]
    for j, seen in enumerate(obs):
        for i, u in seen:
            lines.append(f"{i} {j} {u[0]:.6f} {u[1]:.6f}")
    for R, t, fi, k1, k2 in cams:
        # Perturbed start: 0.2 degree, 2 cm, focal 1 %.
        # (The centre is perturbed, not t = -R C, whose error grows with |C|.)
        Rp = rodrigues(rng.normal(0, 0.0035, 3)) @ R
        w = rotation_vector(Rp)
        tp = -Rp @ (-R.T @ t + rng.normal(0, 0.02, 3))
        vals = [*w, *tp, fi * (1 + rng.normal(0, 0.01)), k1, k2]
        lines.extend(f"{v:.12g}" for v in vals)
    for X in pts:
        lines.extend(f"{v:.12g}" for v in X + rng.normal(0, 0.02, 3))
    with open(a.out, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print(f"{a.out}: {n} cameras, {len(pts)} points, {sum(len(s) for s in obs)} observations")


def rotation_vector(R):
    c = np.clip((np.trace(R) - 1) / 2, -1, 1)
    t = np.arccos(c)
    if t < 1e-12:
        return np.zeros(3)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w * t / (2 * np.sin(t))


if __name__ == "__main__":
    main()
