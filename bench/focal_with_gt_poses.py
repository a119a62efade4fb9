#!/usr/bin/env python3
"""Which focal a model's tracks support when the poses are the ground truth's.

The tracks (every 3D point's observations, seen in at least three images) of a
finished COLMAP text model are re-triangulated through the ground-truth cameras of a
Strecha-layout dataset (gt/*.camera: K, distortion, R camera-to-world, centre) with
the principal point at the ground truth's and one focal length f on a grid around
the reference ((fx + fy) / 2); the truncated sum of squared reprojection errors (at
2 px) is printed for each f, and for the reference's own fx, fy and square variants.

Tells the tracks (keypoints, matching) apart from the adjustment: if the minimum
lies at the reference focal, the keypoints agree with the ground truth and a focal
error of a free reconstruction comes from how the focal trades against the poses.

Usage: bench/.venv/bin/python bench/focal_with_gt_poses.py MODEL_DIR DATASET_DIR
"""
import glob
import os
import sys

import numpy as np


def ground_truth(gt_dir):
    out = {}
    for f in sorted(glob.glob(os.path.join(gt_dir, "*.camera"))):
        v = np.loadtxt(f, max_rows=8)
        out[os.path.basename(f)[: -len(".camera")]] = (v[0:3], v[4:7], v[7])
    return out


def read_observations(model):
    """(image name per observation, pixel in the ground truth's convention, point index)."""
    lines = [l for l in open(os.path.join(model, "images.txt")) if not l.startswith("#")]
    names, img, uv, pid = [], [], [], []
    for i in range(0, len(lines), 2):
        names.append(lines[i].split()[9])
        p = np.array(lines[i + 1].split(), dtype=float).reshape(-1, 3)
        p = p[p[:, 2] >= 0]
        img += [len(names) - 1] * len(p)
        uv.append(p[:, :2] - 0.5)  # COLMAP puts pixel centres at +0.5
        pid.append(p[:, 2].astype(int))
    img, uv, pid = np.array(img), np.concatenate(uv), np.concatenate(pid)
    _, pidx = np.unique(pid, return_inverse=True)
    keep = np.bincount(pidx)[pidx] >= 3
    _, pidx = np.unique(pidx[keep], return_inverse=True)
    return names, img[keep], uv[keep], pidx


class Tracks:
    def __init__(self, model, gt_dir):
        gt = ground_truth(gt_dir)
        names, img, self.uv, self.pidx = read_observations(model)
        self.n_points = int(self.pidx.max()) + 1
        self.R = np.array([gt[n][1] for n in names])[img]
        self.C = np.array([gt[n][2] for n in names])[img]
        self.K = gt[names[0]][0]

    def _sum(self, values, shape):
        out = np.zeros((self.n_points,) + shape)
        np.add.at(out, self.pidx, values)
        return out

    def cost(self, fx, fy, cx, cy, bound=2.0):
        """Truncated SSE after triangulating every track (rays' midpoint, then
        Gauss-Newton on the reprojection error over the inliers) through K(fx, fy, cx, cy)."""
        n = len(self.uv)
        d = np.stack([(self.uv[:, 0] - cx) / fx, (self.uv[:, 1] - cy) / fy, np.ones(n)], 1)
        d = np.einsum("nij,nj->ni", self.R, d)
        d /= np.linalg.norm(d, axis=1)[:, None]
        A = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
        X = np.linalg.solve(self._sum(A, (3, 3)), self._sum(np.einsum("nij,nj->ni", A, self.C), (3,))[..., None])[..., 0]
        w = np.ones(n)
        for it in range(8):
            Xc = np.einsum("nji,nj->ni", self.R, X[self.pidx] - self.C)
            z = Xc[:, 2]
            r = np.stack([fx * Xc[:, 0] / z + cx - self.uv[:, 0], fy * Xc[:, 1] / z + cy - self.uv[:, 1]], 1)
            if it in (2, 5):
                w = (np.linalg.norm(r, axis=1) < bound).astype(float)
            J = np.zeros((n, 2, 3))
            J[:, 0, 0] = fx / z
            J[:, 0, 2] = -fx * Xc[:, 0] / z**2
            J[:, 1, 1] = fy / z
            J[:, 1, 2] = -fy * Xc[:, 1] / z**2
            J = np.einsum("nij,nkj->nik", J, self.R)
            H = self._sum(np.einsum("nki,nkj->nij", J, J) * w[:, None, None], (3, 3)) + 1e-9 * np.eye(3)
            g = self._sum(np.einsum("nki,nk->ni", J, r) * w[:, None], (3,))
            X = X - np.linalg.solve(H, g[..., None])[..., 0]
        Xc = np.einsum("nji,nj->ni", self.R, X[self.pidx] - self.C)
        e2 = (fx * Xc[:, 0] / Xc[:, 2] + cx - self.uv[:, 0]) ** 2 + (fy * Xc[:, 1] / Xc[:, 2] + cy - self.uv[:, 1]) ** 2
        return float(np.minimum(e2, bound * bound).sum())


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    t = Tracks(sys.argv[1], os.path.join(sys.argv[2], "gt"))
    K = t.K
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    f_ref = 0.5 * (fx + fy)
    print(f"# {sys.argv[1]}: {t.n_points} tracks, {len(t.uv)} observations, ground-truth poses")
    print("| fx | fy | vs reference % | truncated SSE px² |")
    print("|---|---|---|---|")
    rows = [(f_ref * (1 + d), f_ref * (1 + d)) for d in (-0.005, -0.003, -0.0015, 0.0, 0.0015, 0.003, 0.005)]
    rows += [(fx, fy), (fx, fx), (fy, fy)]
    for a, b in rows:
        print(f"| {a:.2f} | {b:.2f} | {100 * (0.5 * (a + b) / f_ref - 1):+.3f} | {t.cost(a, b, cx, cy):.1f} |")


if __name__ == "__main__":
    main()
