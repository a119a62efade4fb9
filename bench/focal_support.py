#!/usr/bin/env python3
"""Which focal length a model's own tracks support: COLMAP's bundle adjuster
(pycolmap) re-adjusts a finished COLMAP model (ours, or COLMAP's) with the focal
lengths free and the principal point held where the model has it, then with both
free, and prints fx, fy and their errors against a Strecha ground-truth K.

Used to tell a bias of our features or adjustment from what the photos support:
run it on a Parallax model and on a COLMAP model of the same photos (both made with
the ground-truth K, e.g. by bench/reconstruct_vs_colmap.py, or `parallax reconstruct
--camera`).

Then the profile of the cost along the focal with everything else free: the focal
(and principal point) held at values around the model's, poses and points
re-adjusted, the truncated sum of squared reprojection errors over the same
observations, and its rise over the best in units of the noise variance (a chi-square
with one degree of freedom under independent errors: 1 is one standard deviation).
How firmly the tracks put the focal where they put it: the distance to the reference
focal in those units says whether a difference is noise or a systematic disagreement.

Usage: bench/.venv/bin/python bench/focal_support.py MODEL_DIR DATASET_DIR
"""
import os, sys
import numpy as np
import pycolmap


def main():
    model, ds = sys.argv[1], sys.argv[2]
    k = [float(v) for v in open(os.path.join(ds, "K.txt")).read().split()]
    fx0, fy0 = k[0], k[4]
    print(f"# {model} against {ds} (fx {fx0}, fy {fy0})")
    print("| refined | fx | fy | fx error % | fy error % | mean % |")
    print("|---|---|---|---|---|---|")
    for free_pp in (False, True):
        r = pycolmap.Reconstruction(model)
        o = pycolmap.BundleAdjustmentOptions()
        o.refine_focal_length = True
        o.refine_principal_point = free_pp
        o.refine_extra_params = False
        pycolmap.bundle_adjustment(r, o)
        for c in r.cameras.values():
            p = list(c.params)
            fx, fy = (p[0], p[1]) if c.model.name in ("PINHOLE", "OPENCV") else (p[0], p[0])
            ex, ey = 100 * (fx - fx0) / fx0, 100 * (fy - fy0) / fy0
            what = "focal, principal point" if free_pp else "focal"
            print(f"| {what} | {fx:.2f} | {fy:.2f} | {ex:+.3f} | {ey:+.3f} | {(abs(ex) + abs(ey)) / 2:.3f} |")

    profile(model, 0.5 * (fx0 + fy0))


def truncated_sse(r, bound=4.0):
    sse, n = 0.0, 0
    for p in r.points3D.values():
        for el in p.track.elements:
            im = r.images[el.image_id]
            pr = r.cameras[im.camera_id].img_from_cam(im.cam_from_world() * p.xyz)
            sse += min(float(np.sum((pr - im.points2D[el.point2D_idx].xy) ** 2)), bound * bound)
            n += 1
    return sse, n


def profile(model, f_ref):
    base = pycolmap.Reconstruction(model)
    f0 = float(list(base.cameras.values())[0].params[0])
    rows = []
    for f in sorted({f0 * (1 + d) for d in (-0.003, -0.0015, 0.0, 0.0015, 0.003)} | {f_ref}):
        r = pycolmap.Reconstruction(model)
        for c in r.cameras.values():
            p = np.array(c.params)
            p[0] = f
            if c.model.name in ("PINHOLE", "OPENCV"):
                p[1] = f * p[1] / float(c.params[0])
            c.params = p
        o = pycolmap.BundleAdjustmentOptions()
        o.refine_focal_length = False
        o.refine_principal_point = False
        o.refine_extra_params = False
        pycolmap.bundle_adjustment(r, o)
        rows.append((f, *truncated_sse(r)))
    n = rows[0][2]
    points = len(base.points3D)
    dof = 2 * n - 3 * points - 6 * len(base.images)
    best = min(s for _, s, _ in rows)
    sigma2 = best / dof
    print(f"\n# cost along the focal, poses and points free ({n} observations, noise {sigma2 ** 0.5:.3f} px)")
    print("| focal | vs reference % | truncated SSE px² | rise / noise variance |")
    print("|---|---|---|---|")
    for f, s, _ in rows:
        print(f"| {f:.2f} | {100 * (f / f_ref - 1):+.3f} | {s:.1f} | {(s - best) / sigma2:.1f} |")


if __name__ == "__main__":
    main()
