#!/usr/bin/env python3
"""Robust estimation, Parallax vs PoseLib, on the same correspondences.

For each problem (essential / relative pose, fundamental, homography, absolute pose)
this generates N synthetic scenes (1000 correspondences, 1 px Gaussian noise, 50 %
uniformly random outliers, 4 px threshold), runs `parallax geometry ...` on the
written files and PoseLib on the same arrays, and prints the median time per estimate
(Parallax: the `time_ms` the CLI reports, estimation only; PoseLib: the wall time of
the Python call) with their ratio, and the median accuracy of both.

Usage: bash bench/setup.sh && cargo build --release &&
       bench/.venv/bin/python bench/solvers_vs_poselib.py [--scenes 20] [--points 1000]
"""
import argparse, json, os, platform, subprocess, tempfile, time
import numpy as np
import poselib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "parallax")
REPEAT = 1
W, H, F = 1280, 960, 1100.0
K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])
CAM_SPEC = f"PINHOLE:{F},{F},{W/2},{H/2}"
CAM_PL = {"model": "PINHOLE", "width": W, "height": H, "params": [F, F, W / 2, H / 2]}


def rot_angle_deg(a, b):
    c = (np.trace(a.T @ b) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def vec_angle_deg(a, b):
    return np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def look_at(rng, c, target):
    z = target - c
    z /= np.linalg.norm(z)
    x = np.cross(rng.normal(size=3), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])  # rows: camera axes -> cam_from_world rotation


def project(X, R, t):
    Xc = X @ R.T + t
    p = Xc @ K.T
    return p[:, :2] / p[:, 2:], Xc[:, 2]


def scene(rng, n, planar=False):
    """Camera 1 at the origin; camera 2 at distance 2 looking at the scene centre."""
    centre = np.array([0, 0, 8.0])
    normal = rng.normal(size=3)
    normal = (normal / np.linalg.norm(normal) * np.sign(normal[2]) + np.array([0, 0, 1.2]))
    normal /= np.linalg.norm(normal)
    while True:
        c2 = rng.normal(size=3)
        c2 *= 2.0 / np.linalg.norm(c2)
        R = look_at(rng, c2, centre + rng.normal(size=3) * 0.3)
        t = -R @ c2
        px = np.column_stack([rng.uniform(0, W, 4 * n), rng.uniform(0, H, 4 * n), np.ones(4 * n)])
        rays = px @ np.linalg.inv(K).T
        if planar:
            depth = (normal @ centre) / (rays @ normal)
        else:
            depth = rng.uniform(4, 12, 4 * n)
        X = rays * depth[:, None]
        p2, z2 = project(X, R, t)
        ok = (depth > 0.5) & (z2 > 0.5) & (p2[:, 0] >= 0) & (p2[:, 0] <= W) & (p2[:, 1] >= 0) & (p2[:, 1] <= H)
        if ok.sum() >= n:
            X, p1, p2 = X[ok][:n], px[ok][:n, :2], p2[ok][:n]
            return X, p1, p2, R, t


def corrupt(rng, a, b, ratio=0.5, noise=1.0):
    n = len(a)
    out = rng.uniform(size=n) < ratio
    a = a + rng.normal(size=a.shape) * noise
    b = b + rng.normal(size=b.shape) * noise
    b[out] = np.column_stack([rng.uniform(0, W, out.sum()), rng.uniform(0, H, out.sum())])
    return a, b, ~out


def run_parallax(args, tmp):
    out = os.path.join(tmp, "out.json")
    subprocess.run([BIN, "geometry", *args, "--repeat", str(REPEAT), "--json", out], check=True, capture_output=True)
    with open(out) as f:
        return json.load(f)


def timed(call):
    """Runs `call` REPEAT times; its last result and the median wall time in ms."""
    times = []
    for _ in range(REPEAT):
        t0 = time.perf_counter()
        out = call()
        times.append((time.perf_counter() - t0) * 1e3)
    return out, float(np.median(times))


def write(path, rows):
    np.savetxt(path, rows, fmt="%.10f")


def sampson(Fm, a, b):
    a = np.column_stack([a, np.ones(len(a))])
    b = np.column_stack([b, np.ones(len(b))])
    Fa = a @ Fm.T
    Ftb = b @ Fm
    c = np.sum(b * Fa, axis=1)
    return np.abs(c) / np.sqrt(Fa[:, 0] ** 2 + Fa[:, 1] ** 2 + Ftb[:, 0] ** 2 + Ftb[:, 1] ** 2)


def transfer(Hm, a, b):
    q = np.column_stack([a, np.ones(len(a))]) @ Hm.T
    return np.linalg.norm(q[:, :2] / q[:, 2:] - b, axis=1)


def pr(found, truth):
    found = np.asarray(found, bool)
    tp = (found & truth).sum()
    return tp / truth.sum(), tp / max(found.sum(), 1)


def mask(idx, n):
    m = np.zeros(n, bool)
    m[list(idx)] = True
    return m


def main():
    global BIN, REPEAT
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--points", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=1, help="runs per estimate on both sides; the median time counts")
    ap.add_argument("--bin", default=BIN, help="the parallax binary")
    args = ap.parse_args()
    BIN, REPEAT = args.bin, max(1, args.repeat)
    rng = np.random.default_rng(args.seed)
    ropt = {"max_epipolar_error": 4.0, "max_reproj_error": 4.0, "success_prob": 0.9999, "min_iterations": 100, "max_iterations": 10000}
    res = {k: {"ours_ms": [], "pl_ms": [], "ours_acc": [], "pl_acc": [], "ours_pr": [], "pl_pr": []} for k in ["essential", "fundamental", "homography", "absolute pose"]}
    with tempfile.TemporaryDirectory() as tmp:
        mpath = os.path.join(tmp, "m.txt")
        for s in range(args.scenes):
            # Relative pose and fundamental matrix.
            X, p1, p2, R, t = scene(rng, args.points)
            a, b, inl = corrupt(rng, p1, p2)
            write(mpath, np.column_stack([a, b]))
            j = run_parallax(["essential", "--matches", mpath, "--camera", CAM_SPEC, "--seed", str(s)], tmp)
            r = res["essential"]
            r["ours_ms"].append(j["time_ms"])
            r["ours_acc"].append((rot_angle_deg(np.array(j["R"]), R), vec_angle_deg(np.array(j["t"]), t)))
            r["ours_pr"].append(pr(mask(j["inliers"], len(a)), inl))
            (pose, info), ms = timed(lambda: poselib.estimate_relative_pose(a, b, CAM_PL, CAM_PL, ropt, {}))
            r["pl_ms"].append(ms)
            r["pl_acc"].append((rot_angle_deg(pose.R, R), vec_angle_deg(pose.t, t)))
            r["pl_pr"].append(pr(info["inliers"], inl))

            j = run_parallax(["fundamental", "--matches", mpath, "--seed", str(s)], tmp)
            r = res["fundamental"]
            r["ours_ms"].append(j["time_ms"])
            r["ours_acc"].append((np.mean(sampson(np.array(j["F"]), p1[inl], p2[inl])),))
            r["ours_pr"].append(pr(mask(j["inliers"], len(a)), inl))
            (Fm, info), ms = timed(lambda: poselib.estimate_fundamental(a, b, ropt, {}))
            r["pl_ms"].append(ms)
            r["pl_acc"].append((np.mean(sampson(Fm, p1[inl], p2[inl])),))
            r["pl_pr"].append(pr(info["inliers"], inl))

            # Homography of a planar scene.
            X, p1, p2, R, t = scene(rng, args.points, planar=True)
            a, b, inl = corrupt(rng, p1, p2)
            write(mpath, np.column_stack([a, b]))
            j = run_parallax(["homography", "--matches", mpath, "--seed", str(s)], tmp)
            r = res["homography"]
            r["ours_ms"].append(j["time_ms"])
            r["ours_acc"].append((np.mean(transfer(np.array(j["H"]), p1[inl], p2[inl])),))
            r["ours_pr"].append(pr(mask(j["inliers"], len(a)), inl))
            (Hm, info), ms = timed(lambda: poselib.estimate_homography(a, b, ropt, {}))
            r["pl_ms"].append(ms)
            r["pl_acc"].append((np.mean(transfer(Hm, p1[inl], p2[inl])),))
            r["pl_pr"].append(pr(info["inliers"], inl))

            # Absolute pose: camera 2 of a general scene.
            X, p1, p2, R, t = scene(rng, args.points)
            _, b, inl = corrupt(rng, p1, p2)
            write(mpath, np.column_stack([X, b]))
            j = run_parallax(["pnp", "--correspondences", mpath, "--camera", CAM_SPEC, "--seed", str(s)], tmp)
            r = res["absolute pose"]
            c_true = -R.T @ t
            r["ours_ms"].append(j["time_ms"])
            r["ours_acc"].append((rot_angle_deg(np.array(j["R"]), R), np.linalg.norm(np.array(j["center"]) - c_true)))
            r["ours_pr"].append(pr(mask(j["inliers"], len(b)), inl))
            (pose, info), ms = timed(lambda: poselib.estimate_absolute_pose(b, X, CAM_PL, ropt, {}))
            r["pl_ms"].append(ms)
            r["pl_acc"].append((rot_angle_deg(pose.R, R), np.linalg.norm(pose.center() - c_true)))
            r["pl_pr"].append(pr(info["inliers"], inl))

    units = {"essential": ("rot deg", "t deg"), "fundamental": ("epi px",), "homography": ("transfer px",), "absolute pose": ("rot deg", "centre m")}
    print(f"# Parallax vs PoseLib {poselib.__version__}: {args.scenes} scenes x {args.points} correspondences, 1 px noise, 50 % outliers, 4 px threshold, median of {REPEAT} run(s) per estimate")
    print(f"# machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; one thread each")
    print("| problem | Parallax ms | PoseLib ms | time ratio (ours/PoseLib) | Parallax accuracy (median) | PoseLib accuracy (median) | recall/precision ours | recall/precision PoseLib |")
    print("|---|---|---|---|---|---|---|---|")
    for k, r in res.items():
        om, pm = np.median(r["ours_ms"]), np.median(r["pl_ms"])
        oa = np.median(np.array(r["ours_acc"]), axis=0)
        pa = np.median(np.array(r["pl_acc"]), axis=0)
        acc = lambda v: ", ".join(f"{x:.4f} {u}" for x, u in zip(v, units[k]))
        opr = np.min(np.array(r["ours_pr"]), axis=0)
        ppr = np.min(np.array(r["pl_pr"]), axis=0)
        print(f"| {k} | {om:.2f} | {pm:.2f} | {om/pm:.2f} | {acc(oa)} | {acc(pa)} | {opr[0]:.3f}/{opr[1]:.3f} | {ppr[0]:.3f}/{ppr[1]:.3f} |")
    print("(recall/precision: the worst scene)")


if __name__ == "__main__":
    main()
