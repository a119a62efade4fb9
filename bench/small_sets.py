#!/usr/bin/env python3
"""Three or four photos without intrinsics: subsets of the Strecha sets (full and
quarter resolution), reconstructed by Parallax without and with the reference K,
and optionally by COLMAP without intrinsics (`--colmap`), scored by
../shared/tools/eval_sfm.py. Each subset is a temporary folder of links (images/,
gt/, K.txt) laid out like the sets themselves.

Prints per subset: registered images, mean centre error (mm), focal and principal
point errors, and the model's own focal (formal, and under smooth per-image
errors) and principal-point uncertainties (summary.json; "(prior)" where the prior holds the principal point), then the same
with K, then COLMAP's.

Usage: bench/.venv/bin/python bench/small_sets.py [--threads 2] [--colmap]
"""
import argparse, json, os, subprocess, sys, tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "parallax")
DATA = os.path.join(ROOT, "..", "shared", "data")
EVAL = os.path.join(ROOT, "..", "shared", "tools", "eval_sfm.py")
VS_COLMAP = os.path.join(ROOT, "bench", "reconstruct_vs_colmap.py")

F4 = ["0001", "0004", "0007", "0010"]
HE = ["0000", "0002", "0004", "0006"]
HO = ["0001", "0003", "0005", "0007"]
H3B = ["0001", "0004", "0007"]
H3 = ["0000", "0003", "0006"]
SUBSETS = [
    ("f4", "strecha/fountain-P11", F4),
    ("he", "strecha/Herz-Jesus-P8", HE),
    ("ho", "strecha/Herz-Jesus-P8", HO),
    ("h3b", "strecha/Herz-Jesus-P8", H3B),
    ("h3", "strecha/Herz-Jesus-P8", H3),
    ("qf4", "strecha-quarter/fountain-P11", F4),
    ("qhe", "strecha-quarter/Herz-Jesus-P8", HE),
    ("qho", "strecha-quarter/Herz-Jesus-P8", HO),
    ("qh3b", "strecha-quarter/Herz-Jesus-P8", H3B),
]


def layout(tmp, name, rel, frames):
    src = os.path.join(DATA, rel)
    d = os.path.join(tmp, name)
    for sub in ("images", "gt"):
        os.makedirs(os.path.join(d, sub))
    for f in frames:
        os.symlink(os.path.join(src, "images", f + ".jpg"), os.path.join(d, "images", f + ".jpg"))
        os.symlink(os.path.join(src, "gt", f + ".jpg.camera"), os.path.join(d, "gt", f + ".jpg.camera"))
    os.symlink(os.path.join(src, "K.txt"), os.path.join(d, "K.txt"))
    return d


def parallax(d, out, threads, known):
    k = [float(v) for v in open(os.path.join(d, "K.txt")).read().split()]
    cam = ["--camera", f"PINHOLE:{k[0]},{k[4]},{k[2] + 0.5},{k[5] + 0.5}"] if known else []
    subprocess.run([BIN, "reconstruct", os.path.join(d, "images"), "-o", out, "--threads", str(threads), *cam],
                   check=True, capture_output=True)
    j = json.loads(subprocess.run([sys.executable, EVAL, os.path.join(out, "sparse", "0"), os.path.join(d, "gt")],
                                  check=True, capture_output=True, text=True).stdout)
    s = json.load(open(os.path.join(out, "summary.json")))
    mean = lambda key: (j.get(key) or {}).get("mean", float("nan"))
    cam = s["models"][0]["cameras"][0] if s["models"] else {}
    sigma = cam.get("focal_relative_uncertainty")
    sys_sigma = cam.get("focal_systematic_uncertainty", float("nan"))
    pp_sd = [v if v is not None else float("inf") for v in cam.get("principal_point_uncertainty_px") or [float("nan")] * 2]
    held = {True: "", False: " (prior)", None: ""}[cam.get("principal_point_determined")]
    return (f"{j['num_registered']}/{j['num_gt_images']}", 1e3 * mean("center_error_m"), 100 * mean("focal_rel_error"),
            mean("principal_point_error_px"), float("inf") if sigma is None else 100 * sigma,
            f"{pp_sd[0]:.1f} / {pp_sd[1]:.1f}{held}", float("inf") if sys_sigma is None else 100 * sys_sigma)


def colmap_row(d, threads):
    """COLMAP without intrinsics on the set laid out in `d` (bench/reconstruct_vs_colmap.py):
    its table row's cells, `COLMAP`, total / features / matching / mapping s, registered,
    centre mm, rotation deg, reprojection px, focal %, principal point px."""
    out = subprocess.run([sys.executable, VS_COLMAP, d, "--uncalibrated", "--threads", str(threads)],
                         check=True, capture_output=True, text=True).stdout
    row = next(l for l in out.splitlines() if l.startswith("| COLMAP"))
    return [x.strip() for x in row.strip("|").split("|")]


def colmap(d, threads):
    c = colmap_row(d, threads)
    return c[5], float(c[6]), float(c[9]), float(c[10])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--colmap", action="store_true", help="also COLMAP without intrinsics (pycolmap)")
    a = ap.parse_args()
    head = "| set | no K: registered | centre mm | focal % | pp px | focal uncertainty %: formal / systematic | pp uncertainty cx / cy px | with K: centre mm |"
    rule = "|---|---|---|---|---|---|---|---|"
    if a.colmap:
        head += " COLMAP no K: registered | centre mm | focal % | pp px |"
        rule += "---|---|---|---|"
    print(f"# {a.threads} threads")
    print(head)
    print(rule)
    with tempfile.TemporaryDirectory() as tmp:
        for name, rel, frames in SUBSETS:
            d = layout(tmp, name, rel, frames)
            u = parallax(d, os.path.join(tmp, name + "-u"), a.threads, False)
            k = parallax(d, os.path.join(tmp, name + "-k"), a.threads, True)
            row = f"| {name} | {u[0]} | {u[1]:.2f} | {u[2]:.3f} | {u[3]:.2f} | {u[4]:.3f} / {u[6]:.3f} | {u[5]} | {k[1]:.2f} |"
            if a.colmap:
                c = colmap(d, a.threads)
                row += f" {c[0]} | {c[1]:.2f} | {c[2]:.3f} | {c[3]:.2f} |"
            print(row, flush=True)


if __name__ == "__main__":
    main()
