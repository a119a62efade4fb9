#!/usr/bin/env python3
"""The whole reconstruction, Parallax vs COLMAP (pycolmap, CPU), on the same folder
with the same known intrinsics and thread count, scored by ../shared/tools/eval_sfm.py.

Parallax: `parallax reconstruct IMAGES -o OUT --camera PINHOLE:... --threads N`.
COLMAP: extract_features + match_exhaustive + incremental_mapping (intrinsics fixed).
Prints wall times per stage, their ratio, and both systems' registration, mean
camera-centre error and mean reprojection error.

Usage: bench/.venv/bin/python bench/reconstruct_vs_colmap.py ../shared/data/strecha/fountain-P11 [--threads 2]
"""
import argparse, json, os, subprocess, sys, tempfile, time
import pycolmap

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "parallax")
EVAL = os.path.join(ROOT, "..", "shared", "tools", "eval_sfm.py")


def evaluate(model, gt):
    out = subprocess.run([sys.executable, EVAL, model, gt], check=True, capture_output=True, text=True).stdout
    j = json.loads(out)
    return j["num_registered"], j["num_gt_images"], j["center_error_m"]["mean"], j["mean_reproj_error_px"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    ds = os.path.abspath(a.dataset)
    k = [float(v) for v in open(os.path.join(ds, "K.txt")).read().split()]
    fx, fy, cx, cy = k[0], k[4], k[2] + 0.5, k[5] + 0.5
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "parallax")
        t0 = time.perf_counter()
        subprocess.run([BIN, "reconstruct", os.path.join(ds, "images"), "-o", out, "--camera", f"PINHOLE:{fx},{fy},{cx},{cy}",
                        "--threads", str(a.threads)], check=True, capture_output=True)
        tp = time.perf_counter() - t0
        stages = json.load(open(os.path.join(out, "summary.json")))["time_s"]
        ours = evaluate(os.path.join(out, "sparse", "0"), os.path.join(ds, "gt"))

        db = os.path.join(tmp, "colmap.db")
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "PINHOLE"
        reader.camera_params = f"{fx},{fy},{cx},{cy}"
        ext = pycolmap.FeatureExtractionOptions()
        ext.num_threads = a.threads
        ext.use_gpu = False
        mopt = pycolmap.FeatureMatchingOptions()
        mopt.num_threads = a.threads
        mopt.use_gpu = False
        t0 = time.perf_counter()
        pycolmap.extract_features(db, os.path.join(ds, "images"), camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                                  extraction_options=ext, device=pycolmap.Device.cpu)
        t1 = time.perf_counter()
        pycolmap.match_exhaustive(db, matching_options=mopt, device=pycolmap.Device.cpu)
        t2 = time.perf_counter()
        popt = pycolmap.IncrementalPipelineOptions()
        popt.num_threads = a.threads
        popt.ba_refine_focal_length = False
        popt.ba_refine_principal_point = False
        popt.ba_refine_extra_params = False
        cout = os.path.join(tmp, "colmap")
        os.makedirs(cout)
        recs = pycolmap.incremental_mapping(db, os.path.join(ds, "images"), cout, options=popt)
        t3 = time.perf_counter()
        best = max(recs.values(), key=lambda r: r.num_reg_images())
        txt = os.path.join(tmp, "colmap_txt")
        os.makedirs(txt)
        best.write_text(txt)
        theirs = evaluate(txt, os.path.join(ds, "gt"))
    tc = t3 - t0
    print(f"# {a.dataset}, {a.threads} threads, known intrinsics; COLMAP {pycolmap.__version__} CPU")
    print("| system | total s | features s | matching s | mapping s | registered | mean centre error mm | mean reprojection px |")
    print("|---|---|---|---|---|---|---|---|")
    print(f"| Parallax | {tp:.1f} | {stages['features']:.1f} | {stages['matching']:.1f} | {stages['mapping']:.1f} | {ours[0]}/{ours[1]} | {ours[2] * 1e3:.2f} | {ours[3]:.3f} |")
    print(f"| COLMAP | {tc:.1f} | {t1 - t0:.1f} | {t2 - t1:.1f} | {t3 - t2:.1f} | {theirs[0]}/{theirs[1]} | {theirs[2] * 1e3:.2f} | {theirs[3]:.3f} |")
    print(f"time ratio (ours/COLMAP): {tp / tc:.3f}")


if __name__ == "__main__":
    main()
