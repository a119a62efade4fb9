#!/usr/bin/env python3
"""The Oxford dinosaur turntable (36 frames, no intrinsics), Parallax vs COLMAP
(pycolmap, CPU), as seed 003 proposes to assess it: the camera centres should lie on
a circle. Prints per system: registered frames, whether the loop is closed (points
seen in frames 35 and 0), RMS distance of the centres from their best-fit plane and
from their best-fit circle (% of the radius), the mean reprojection error of the
given tracks (tracks/rotdino.M_inliers.txt) triangulated through the system's
cameras, and wall time. Parallax runs twice: as photos (SIFT, every pair) and as a
video (`--video`: corners tracked from frame to frame).

Usage: bench/.venv/bin/python bench/turntable_vs_colmap.py [../shared/data/oxford-dinosaur] [--threads 2]
"""
import argparse, os, subprocess, tempfile, time
import numpy as np
import pycolmap

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "parallax")


def qrot(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def read_model(d):
    cam = [l.split() for l in open(os.path.join(d, "cameras.txt")) if not l.startswith("#")][0]
    lines = [l for l in open(os.path.join(d, "images.txt")) if not l.startswith("#")]
    poses, obs = {}, {}
    for i in range(0, len(lines), 2):
        h = lines[i].split()
        k = int(h[9][5:8])
        poses[k] = (qrot(list(map(float, h[1:5]))), np.array(list(map(float, h[5:8]))))
        p = lines[i + 1].split()
        obs[k] = {int(p[j + 2]) for j in range(0, len(p), 3) if int(p[j + 2]) >= 0}
    return cam[1], list(map(float, cam[4:])), poses, obs


def project(model, params, xc):
    u, v = xc[0] / xc[2], xc[1] / xc[2]
    if model == "SIMPLE_PINHOLE":
        f, cx, cy = params[:3]; return np.array([f * u + cx, f * v + cy])
    if model == "PINHOLE":
        fx, fy, cx, cy = params[:4]; return np.array([fx * u + cx, fy * v + cy])
    if model == "SIMPLE_RADIAL":
        f, cx, cy, k = params; r = 1 + k * (u * u + v * v); return np.array([f * u * r + cx, f * v * r + cy])
    if model == "RADIAL":
        f, cx, cy, k1, k2 = params; r2 = u * u + v * v; r = 1 + k1 * r2 + k2 * r2 * r2
        return np.array([f * u * r + cx, f * v * r + cy])
    if model == "OPENCV":
        fx, fy, cx, cy, k1, k2, p1, p2 = params; r2 = u * u + v * v; r = 1 + k1 * r2 + k2 * r2 * r2
        du = u * r + 2 * p1 * u * v + p2 * (r2 + 2 * u * u); dv = v * r + p1 * (r2 + 2 * v * v) + 2 * p2 * u * v
        return np.array([fx * du + cx, fy * dv + cy])
    raise ValueError(model)


def unproject(model, params, px):
    x = np.array([0.0, 0.0])
    for _ in range(50):  # Gauss-Newton on the projection of (x, y, 1)
        p = project(model, params, np.array([x[0], x[1], 1.0]))
        J = np.zeros((2, 2)); e = 1e-7
        for k in range(2):
            d = x.copy(); d[k] += e
            J[:, k] = (project(model, params, np.array([d[0], d[1], 1.0])) - p) / e
        x = x - np.linalg.solve(J, p - px)
    return x


def circle_metrics(C):
    m = C.mean(0); _, _, Vt = np.linalg.svd(C - m)
    d = (C - m) @ Vt[2]; P = (C - m) @ Vt[:2].T
    A = np.c_[2 * P, np.ones(len(P))]; s = np.linalg.lstsq(A, (P ** 2).sum(1), rcond=None)[0]
    c = s[:2]; r = np.sqrt(s[2] + c @ c)
    return 100 * np.sqrt(np.mean(d ** 2)) / r, 100 * np.sqrt(np.mean((np.linalg.norm(P - c, axis=1) - r) ** 2)) / r


def track_error(model, params, poses, tracks_file):
    M = np.loadtxt(tracks_file)
    errs = []
    for t in range(M.shape[1]):
        obs = [(k, M[2 * k:2 * k + 2, t]) for k in range(M.shape[0] // 2) if M[2 * k, t] != 0 or M[2 * k + 1, t] != 0]
        obs = [(k, x) for k, x in obs if k in poses]
        if len(obs) < 2:
            continue
        A = []
        for k, x in obs:
            R, tr = poses[k]; P = np.c_[R, tr]; n = unproject(model, params, x)
            A += [n[0] * P[2] - P[0], n[1] * P[2] - P[1]]
        X = np.linalg.svd(np.array(A))[2][-1]; X = X[:3] / X[3]
        for k, x in obs:
            R, tr = poses[k]
            errs.append(np.linalg.norm(project(model, params, R @ X + tr) - x))
    return float(np.mean(errs))


def assess(name, model_dir, ds, seconds):
    model, params, poses, obs = read_model(model_dir)
    C = np.array([-poses[k][0].T @ poses[k][1] for k in sorted(poses)])
    plane, circle = circle_metrics(C)
    loop = len(obs.get(0, set()) & obs.get(35, set()))
    te = track_error(model, params, poses, os.path.join(ds, "tracks", "rotdino.M_inliers.txt"))
    print(f"| {name} | {seconds:.1f} | {len(poses)}/36 | {loop} | {model} | {plane:.4f} | {circle:.4f} | {te:.3f} |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset", nargs="?", default=os.path.join(ROOT, "..", "shared", "data", "oxford-dinosaur"))
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    ds = os.path.abspath(a.dataset)
    images = os.path.join(ds, "images")
    print(f"# {ds}, {a.threads} threads, no intrinsics; COLMAP {pycolmap.__version__} CPU")
    print("| system | total s | registered | points in frames 35 and 0 | camera model | plane RMS % of radius | circle RMS % of radius | given tracks reprojection px |")
    print("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "parallax")
        t0 = time.perf_counter()
        subprocess.run([BIN, "reconstruct", images, "-o", out, "--threads", str(a.threads)], check=True, capture_output=True)
        assess("Parallax", os.path.join(out, "sparse", "0"), ds, time.perf_counter() - t0)
        # The frames as a video: corners tracked from frame to frame (no loop closing).
        out = os.path.join(tmp, "parallax-video")
        t0 = time.perf_counter()
        subprocess.run([BIN, "reconstruct", images, "-o", out, "--threads", str(a.threads), "--video"], check=True,
                       capture_output=True)
        assess("Parallax --video", os.path.join(out, "sparse", "0"), ds, time.perf_counter() - t0)

        db = os.path.join(tmp, "colmap.db")
        ext = pycolmap.FeatureExtractionOptions(); ext.num_threads = a.threads; ext.use_gpu = False
        mopt = pycolmap.FeatureMatchingOptions(); mopt.num_threads = a.threads; mopt.use_gpu = False
        t0 = time.perf_counter()
        pycolmap.extract_features(db, images, camera_mode=pycolmap.CameraMode.SINGLE, extraction_options=ext, device=pycolmap.Device.cpu)
        pycolmap.match_exhaustive(db, matching_options=mopt, device=pycolmap.Device.cpu)
        popt = pycolmap.IncrementalPipelineOptions(); popt.num_threads = a.threads
        cout = os.path.join(tmp, "colmap"); os.makedirs(cout)
        recs = pycolmap.incremental_mapping(db, images, cout, options=popt)
        tc = time.perf_counter() - t0
        best = max(recs.values(), key=lambda r: r.num_reg_images())
        txt = os.path.join(tmp, "colmap_txt"); os.makedirs(txt); best.write_text(txt)
        assess("COLMAP", txt, ds, tc)


if __name__ == "__main__":
    main()
