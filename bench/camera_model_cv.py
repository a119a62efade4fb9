#!/usr/bin/env python3
"""Leave-one-image-out cross-validation of camera models on a finished model (COLMAP
text format, e.g. OUT/sparse/0 of `parallax reconstruct`), with COLMAP's adjuster.

For each candidate model and each registered image: the image is left out (its
observations dropped, points left with fewer than two observations dropped), the
rest is bundle-adjusted with focal, principal point and distortion free (no prior),
the left-out image is resected (PnP + refinement, intrinsics held) against the
adjusted points, and its residuals are kept (clipped at 4 px). Intrinsics that fit
something of the training images' own (not of the lens) do not carry over to a new
image; a real lens pattern does. Prints the held-out RMSE per model and the
parameters of the fit with every image, then each model against the first: the
mean per-image difference of held-out mean squared error (% of the first's), its
standard error over the images, and their ratio t (negative: the model predicts
new images better).

Usage: bench/.venv/bin/python bench/camera_model_cv.py MODEL_DIR [MODEL ...]
"""
import sys, tempfile

import numpy as np
import pycolmap

def load(d):
    cams = {}
    for l in open(d + '/cameras.txt'):
        if l.startswith('#') or not l.strip(): continue
        t = l.split(); cams[int(t[0])] = (t[1], int(t[2]), int(t[3]), list(map(float, t[4:])))
    pts = {}
    for l in open(d + '/points3D.txt'):
        if l.startswith('#') or not l.strip(): continue
        t = l.split(); pts[int(t[0])] = [float(x) for x in t[1:4]]
    ims = {}
    L = [l for l in open(d + '/images.txt') if not l.startswith('#')]
    for i in range(0, len(L) - 1, 2):
        t = L[i].split()
        if not t: continue
        o = L[i + 1].split()
        xy = np.array(list(map(float, o))).reshape(-1, 3) if o else np.zeros((0, 3))
        ims[int(t[0])] = (t[1:8], int(t[8]), t[9], xy)
    return cams, pts, ims

def conv(cam, model):
    m, w, h, p = cam
    if m in ('SIMPLE_PINHOLE', 'SIMPLE_RADIAL', 'RADIAL'): fx = fy = p[0]; cx, cy = p[1], p[2]
    else: fx, fy, cx, cy = p[:4]
    f = 0.5 * (fx + fy)
    return {'SIMPLE_PINHOLE': [f, cx, cy], 'PINHOLE': [fx, fy, cx, cy], 'SIMPLE_RADIAL': [f, cx, cy, 0],
            'RADIAL': [f, cx, cy, 0, 0], 'OPENCV': [fx, fy, cx, cy, 0, 0, 0, 0]}[model]

def write(d, cams, pts, ims, model, skip):
    # observations of kept images per point
    obs = {}
    for iid, (pose, cid, name, xy) in ims.items():
        if iid == skip: continue
        for k, (x, y, p) in enumerate(xy):
            if p >= 0: obs.setdefault(int(p), []).append((iid, k))
    keep = {p for p, o in obs.items() if len(o) >= 2}
    with open(d + '/cameras.txt', 'w') as f:
        for cid, c in cams.items():
            f.write(f"{cid} {model} {c[1]} {c[2]} " + " ".join(map(str, conv(c, model))) + "\n")
    with open(d + '/images.txt', 'w') as f:
        for iid, (pose, cid, name, xy) in ims.items():
            if iid == skip: continue
            f.write(f"{iid} {' '.join(pose)} {cid} {name}\n")
            f.write(" ".join(f"{x} {y} {int(p) if int(p) in keep else -1}" for x, y, p in xy) + "\n")
    with open(d + '/points3D.txt', 'w') as f:
        for p in keep:
            X = pts[p]
            f.write(f"{p} {X[0]} {X[1]} {X[2]} 0 0 0 0 " + " ".join(f"{i} {k}" for i, k in obs[p]) + "\n")

def main():
    d = sys.argv[1]
    models = sys.argv[2:] or ['SIMPLE_PINHOLE', 'PINHOLE', 'SIMPLE_RADIAL', 'RADIAL', 'OPENCV']
    cams, pts, ims = load(d)
    per = {}
    for model in models:
        sse, n, full = 0.0, 0, None
        per[model] = {}
        for skip in list(ims) + [None]:
            with tempfile.TemporaryDirectory() as t:
                write(t, cams, pts, ims, model, skip)
                r = pycolmap.Reconstruction(t)
            o = pycolmap.BundleAdjustmentOptions()
            o.refine_focal_length = True; o.refine_principal_point = True; o.refine_extra_params = True
            o.ceres.solver_options.max_num_iterations = 100
            pycolmap.bundle_adjustment(r, o)
            if skip is None:
                full = r; continue
            pose, cid, name, xy = ims[skip]
            cam = r.cameras[cid]
            p2, p3 = [], []
            for x, y, p in xy:
                if p >= 0 and int(p) in r.points3D:
                    p2.append([x, y]); p3.append(r.points3D[int(p)].xyz)
            p2, p3 = np.array(p2), np.array(p3)
            ro = pycolmap.AbsolutePoseRefinementOptions(); ro.refine_focal_length = False; ro.refine_extra_params = False
            eo = pycolmap.AbsolutePoseEstimationOptions(); eo.ransac.max_error = 4.0
            res = pycolmap.estimate_and_refine_absolute_pose(p2, p3, cam, eo, ro)
            if res is None:
                print(model, 'fold', skip, 'failed'); continue
            T = res['cam_from_world']
            Xc = np.array([T * X for X in p3])
            uv = np.array(cam.img_from_cam(Xc))
            e2 = ((uv - p2) ** 2).sum(1)
            e2 = np.minimum(e2, 16.0)
            sse += e2.sum(); n += len(e2)
            per[model][skip] = (e2.sum(), len(e2))
        c = list(full.cameras.values())[0]
        print(f"{d} {model:15s} cv_rmse {np.sqrt(sse / n):.5f} n {n} params {np.round(c.params, 4).tolist()}", flush=True)

    return per

per = main()
ms = list(per)
base = ms[0]
for m in ms[1:]:
    common = [i for i in per[base] if i in per[m]]
    d = np.array([(per[m][i][0] - per[base][i][0]) / per[base][i][1] for i in common])
    tot = sum(per[base][i][0] for i in common) / sum(per[base][i][1] for i in common)
    print(f"{m} vs {base}: mean per-image diff {d.mean()/tot*100:+.3f} % of MSE, SE {d.std(ddof=1)/np.sqrt(len(d))/tot*100:.3f} %, t {d.mean()/(d.std(ddof=1)/np.sqrt(len(d))):+.2f}")
