#!/usr/bin/env python3
"""`parallax planes` on reconstructions: planes found, the share of the points they
hold, each plane's photo-consistency (NCC of its texture against the photos that
gave none of its texels), wall time and peak memory of the command. On a rendered
demo set (`--demo VIEWS`) also the planes' errors against the scene's true wall
(z = 4) and ground (y = 1.5), after aligning the model to the truth by its camera
centres.

No peer builds planar models from a sparse reconstruction (COLMAP meshes dense
depth maps), so there is no ratio here; the numbers are Parallax's alone.

With `--lines` the 3D lines too: their number, the image segments, views per
line, the median RMS distance of their segments' end points (pixels), and the
share lying in the largest plane (within three inlier distances at both ends).

Usage:
  bench/.venv/bin/python bench/planes.py ../shared/data/strecha/fountain-P11 [SET ...] [--with-k] [--lines] [--threads 2]
  bench/.venv/bin/python bench/planes.py --demo 12
"""
import argparse, json, os, subprocess, sys, tempfile, time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "parallax")


def run_measured(cmd, threads):
    """Runs a command to its end; returns (wall s, peak RSS MB, stdout). Its output
    goes to temporary files, so a talkative command cannot block on a full pipe
    while we wait for its resource usage."""
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t = time.time()
        p = subprocess.Popen(cmd, env=env, stdout=out, stderr=err)
        _, status, usage = os.wait4(p.pid, 0)
        wall = time.time() - t
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read().decode(), err.read().decode()
    if status != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{stderr}")
    return wall, usage.ru_maxrss / 1024, stdout


def model_centres(model):
    """name -> camera centre of a COLMAP text model."""
    out = {}
    lines = [l for l in open(os.path.join(model, "images.txt")) if not l.startswith("#")]
    for l in lines[0::2]:
        f = l.split()
        qw, qx, qy, qz, tx, ty, tz = map(float, f[1:8])
        r = quat_to_r(qw, qx, qy, qz)
        out[f[9]] = -r.T @ np.array([tx, ty, tz])
    return out


def quat_to_r(w, x, y, z):
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def umeyama(src, dst):
    """s, R, t with dst ~ s R src + t."""
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    u, d, vt = np.linalg.svd(b.T @ a / len(src))
    s_ = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        s_[2, 2] = -1
    r = u @ s_ @ vt
    scale = np.trace(np.diag(d) @ s_) / (a ** 2).sum(1).mean()
    return scale, r, md - scale * r @ ms


def gt_centres(gt_dir):
    out = {}
    for f in sorted(os.listdir(gt_dir)):
        if f.endswith(".camera"):
            rows = [l.split() for l in open(os.path.join(gt_dir, f)) if l.strip()]
            out[f[: -len(".camera")]] = np.array(list(map(float, rows[7])))
    return out


def report_lines(out_dir, j):
    path = os.path.join(out_dir, "planes", "lines.json")
    if not os.path.exists(path):
        return
    l = json.load(open(path))
    lines = l["lines"]
    segs = sum(s["segments"] for s in l["segments_per_image"])
    if not lines:
        print(f"    lines: none from {segs} segments")
        return
    views = np.mean([len(x["images"]) for x in lines])
    rms = np.median([x["rms_px"] for x in lines])
    on = 0
    if j["planes"]:
        p = j["planes"][0]
        n, off, t = np.array(p["normal"]), p["offset"], j["distance"]
        on = sum(abs(n @ np.array(x["start"]) - off) < 3 * t and abs(n @ np.array(x["end"]) - off) < 3 * t
                 for x in lines)
    print(f"    lines: {len(lines)} from {segs} segments, {views:.1f} views a line, "
          f"median RMS {rms:.3f} px, {100.0 * on / len(lines):.0f} % in the largest plane")


def demo_edges():
    """The demo scene's straight edges (crates/synthetic/src/render.rs): the
    boxes' twelve edges each and the wall's foot on the ground."""
    boxes = [((-2.2, 0.0, -0.5), (-0.7, 1.5, 1.0)), ((0.6, 0.4, 0.2), (1.8, 1.5, 1.4))]
    edges = [(np.array([0.0, 1.5, 4.0]), np.array([1.0, 0.0, 0.0]))]
    for lo, hi in boxes:
        lo, hi = np.array(lo), np.array(hi)
        for axis in range(3):
            others = [k for k in range(3) if k != axis]
            for a in (lo[others[0]], hi[others[0]]):
                for b in (lo[others[1]], hi[others[1]]):
                    p = np.zeros(3)
                    p[others[0]], p[others[1]] = a, b
                    d = np.zeros(3)
                    d[axis] = 1.0
                    edges.append((p, d))
    return edges


def lines_against_edges(out_dir, truth):
    path = os.path.join(out_dir, "planes", "lines.json")
    if not os.path.exists(path):
        return
    s, r, t = truth
    lines = json.load(open(path))["lines"]
    edges = demo_edges()
    good = 0
    for x in lines:
        a = s * r @ np.array(x["start"]) + t
        b = s * r @ np.array(x["end"]) + t
        for p, e in edges:
            off = max(np.linalg.norm(np.cross(q - p, e)) for q in (a, b))
            if off < 0.02:
                good += 1
                break
    print(f"    lines on the scene's true edges (both ends within 0.02): {good} of {len(lines)}")


def report(name, out_dir, wall, rss, truth=None):
    j = json.load(open(os.path.join(out_dir, "planes", "planes.json")))
    planes = j["planes"]
    nccs = [p["photo_consistency"]["mean_ncc"] for p in planes
            if p.get("photo_consistency") and p["photo_consistency"]["mean_ncc"] is not None]
    share = 100.0 * j["points_on_planes"] / max(j["num_points"], 1)
    row = (f"| {name} | {len(planes)} | {j['num_points']} | {share:.0f} % | "
           f"{np.mean(nccs) if nccs else float('nan'):.3f} | {min(nccs) if nccs else float('nan'):.3f} | "
           f"{wall:.2f} | {rss:.0f} |")
    print(row)
    for p in planes:
        pc = p.get("photo_consistency") or {}
        print(f"    plane {p['id']}: {p['num_points']} points, {p['num_cells']} cells, "
              f"texture {p.get('texture_size')}, NCC {pc.get('mean_ncc')}")
    report_lines(out_dir, j)
    if truth is not None:
        lines_against_edges(out_dir, truth)
        s, r, t = truth
        for k, (normal, offset, what) in enumerate([((0, 0, -1), 4.0, "wall"), ((0, -1, 0), 1.5, "ground")]):
            if k >= len(planes):
                print(f"    {what}: not found")
                continue
            p = planes[k]
            n = r @ np.array(p["normal"])
            x = s * r @ (np.array(p["normal"]) * p["offset"]) + t
            angle = np.degrees(np.arccos(np.clip(n @ np.array(normal), -1, 1)))
            print(f"    {what}: normal {angle:.3f} deg off, plane at {-(n @ x):.4f} (truth {offset})")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("sets", nargs="*")
    ap.add_argument("--with-k", action="store_true", help="reconstruct with the set's K.txt")
    ap.add_argument("--demo", type=int, help="a rendered demo set of this many views")
    ap.add_argument("--lines", action="store_true", help="3D lines too (parallax planes --lines)")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    print("| set | planes | points | on planes | mean NCC | least NCC | planes s | peak MB |")
    print("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        if a.demo:
            out = os.path.join(tmp, "demo")
            run_measured([BIN, "demo", "--views", str(a.demo), "-o", out], a.threads)
            wall, rss, _ = run_measured([BIN, "planes", out] + (["--lines"] if a.lines else []), a.threads)
            est = model_centres(os.path.join(out, "sparse", "0"))
            gt = gt_centres(os.path.join(out, "gt"))
            names = sorted(set(est) & set(gt))
            truth = umeyama(np.array([est[n] for n in names]), np.array([gt[n] for n in names]))
            report(f"demo {a.demo} views", out, wall, rss, truth)
        for s in a.sets:
            name = os.path.basename(os.path.normpath(s))
            out = os.path.join(tmp, name)
            cmd = [BIN, "reconstruct", os.path.join(s, "images"), "-o", out,
                   "--threads", str(a.threads)]
            if a.with_k:
                cmd += ["--camera", os.path.join(s, "K.txt")]
            run_measured(cmd, a.threads)
            wall, rss, _ = run_measured([BIN, "planes", out] + (["--lines"] if a.lines else []), a.threads)
            report(name, out, wall, rss)


if __name__ == "__main__":
    main()
