#!/usr/bin/env python3
"""How the focal length a finished model's tracks support depends on what is held
and how residuals are weighed: COLMAP's bundle adjuster (pycolmap) re-adjusts a
COLMAP-text model (poses and points free)

1. with one camera per image (focal free; the principal point held where the model
   has it, then free too): the spread of the per-image focals along the sequence;
2. with the shared camera, focal and principal point free, under COLMAP's losses
   (trivial, Cauchy at 2, 1, 0.5, 0.25 px).

Errors against a Strecha ground-truth K ((fx + fy) / 2 for single-focal models).

Usage: bench/.venv/bin/python bench/focal_sensitivity.py MODEL_DIR DATASET_DIR
"""
import os, sys, tempfile
import numpy as np
import pycolmap


def per_image_copy(src, dst):
    """The model with its one camera copied to each image (COLMAP text)."""
    cams = [l for l in open(os.path.join(src, "cameras.txt")) if not l.startswith("#") and l.strip()]
    assert len(cams) == 1, "expects a model with one camera"
    cam = cams[0].split()
    body = [l.rstrip("\n") for l in open(os.path.join(src, "images.txt")) if not l.startswith("#")]
    images, cameras, k, n = [], [], 0, 0
    while k < len(body):
        if not body[k].strip():
            k += 1
            continue
        t = body[k].split()
        n += 1
        t[8] = str(n)
        cameras.append(" ".join([str(n)] + cam[1:]))
        images += [" ".join(t), body[k + 1]]
        k += 2
    open(os.path.join(dst, "cameras.txt"), "w").write("\n".join(cameras) + "\n")
    open(os.path.join(dst, "images.txt"), "w").write("\n".join(images) + "\n")
    open(os.path.join(dst, "points3D.txt"), "w").write(open(os.path.join(src, "points3D.txt")).read())


def main():
    model, ds = sys.argv[1], sys.argv[2]
    k = [float(v) for v in open(os.path.join(ds, "K.txt")).read().split()]
    f_ref = 0.5 * (k[0] + k[4])
    pct = lambda f: 100 * (f - f_ref) / f_ref
    print(f"# {model} against {ds} (reference focal {f_ref:.2f})")
    with tempfile.TemporaryDirectory() as tmp:
        per_image_copy(model, tmp)
        for free_pp in (False, True):
            r = pycolmap.Reconstruction(tmp)
            o = pycolmap.BundleAdjustmentOptions()
            o.refine_focal_length, o.refine_principal_point, o.refine_extra_params = True, free_pp, False
            pycolmap.bundle_adjustment(r, o)
            rows = []
            for i in sorted(r.images, key=lambda i: r.images[i].name):
                c = r.cameras[r.images[i].camera_id]
                rows.append((r.images[i].name, c.params[0], c.params[-2], c.params[-1]))
            fs = np.array([f for _, f, _, _ in rows])
            what = "focal and principal point per image" if free_pp else "focal per image, principal point held"
            print(f"\n{what}: mean {pct(fs.mean()):+.3f} %, range {pct(fs.min()):+.3f} … {pct(fs.max()):+.3f} %")
            print("| image | focal | error % | cx | cy |\n|---|---|---|---|---|")
            for name, f, cx, cy in rows:
                print(f"| {name} | {f:.1f} | {pct(f):+.3f} | {cx:.1f} | {cy:.1f} |")
    print("\nshared camera, focal and principal point free, by loss:")
    print("| loss | scale px | focal | error % | cx | cy |\n|---|---|---|---|---|---|")
    for loss, scale in [("TRIVIAL", 1.0), ("CAUCHY", 2.0), ("CAUCHY", 1.0), ("CAUCHY", 0.5), ("CAUCHY", 0.25)]:
        r = pycolmap.Reconstruction(model)
        o = pycolmap.BundleAdjustmentOptions()
        o.refine_focal_length, o.refine_principal_point, o.refine_extra_params = True, True, False
        o.ceres.loss_function_type = getattr(pycolmap.LossFunctionType, loss)
        o.ceres.loss_function_scale = scale
        pycolmap.bundle_adjustment(r, o)
        c = list(r.cameras.values())[0]
        f = c.params[0]
        print(f"| {loss.lower()} | {scale} | {f:.2f} | {pct(f):+.3f} | {c.params[-2]:.2f} | {c.params[-1]:.2f} |")


if __name__ == "__main__":
    main()
