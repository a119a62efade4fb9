#!/usr/bin/env python3
"""Which focal length a model's own tracks support: COLMAP's bundle adjuster
(pycolmap) re-adjusts a finished COLMAP model (ours, or COLMAP's) with the focal
lengths free and the principal point held where the model has it, then with both
free, and prints fx, fy and their errors against a Strecha ground-truth K.

Used to tell a bias of our features or adjustment from what the photos support:
run it on a Parallax model and on a COLMAP model of the same photos (both made with
the ground-truth K, e.g. by bench/reconstruct_vs_colmap.py, or `parallax reconstruct
--camera`).

Usage: bench/.venv/bin/python bench/focal_support.py MODEL_DIR DATASET_DIR
"""
import os, sys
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


if __name__ == "__main__":
    main()
