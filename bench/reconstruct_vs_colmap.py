#!/usr/bin/env python3
"""The whole reconstruction, Parallax vs COLMAP (pycolmap, CPU), on the same folder
with the same known intrinsics (or, with --uncalibrated, none) and thread count,
scored by ../shared/tools/eval_sfm.py.

Parallax: `parallax reconstruct IMAGES -o OUT --camera PINHOLE:... --threads N`
(without --camera when uncalibrated: focal priors, self-calibration, model selection).
COLMAP: extract_features + match_exhaustive + incremental_mapping; intrinsics fixed
when known, else COLMAP's defaults (SIMPLE_RADIAL, focal prior 1.2 max(w, h), focal and
distortion refined, principal point at the centre).
Prints wall times per stage, their ratio, and both systems' registration, mean
camera-centre and rotation errors, mean reprojection error and (uncalibrated) the focal
and principal-point errors.

Usage: bench/.venv/bin/python bench/reconstruct_vs_colmap.py ../shared/data/strecha/fountain-P11 [--threads 2] [--uncalibrated] [--repeat 2] [--keep DIR]
"""
import argparse, json, os, shutil, subprocess, sys, tempfile, time
import pycolmap

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "parallax")
EVAL = os.path.join(ROOT, "..", "shared", "tools", "eval_sfm.py")


def evaluate(model, gt):
    out = subprocess.run([sys.executable, EVAL, model, gt], check=True, capture_output=True, text=True).stdout
    j = json.loads(out)
    # Below three registered images there is no similarity alignment: no centre,
    # rotation or intrinsics errors.
    mean = lambda k: (j.get(k) or {}).get("mean", float("nan"))
    return (j["num_registered"], j["num_gt_images"], mean("center_error_m"), j["mean_reproj_error_px"],
            mean("rotation_error_deg"), mean("focal_rel_error"), mean("principal_point_error_px"))


def run_parallax(ds, tmp, a, cam):
    out = os.path.join(tmp, "parallax")
    t0 = time.perf_counter()
    subprocess.run([BIN, "reconstruct", os.path.join(ds, "images"), "-o", out, *cam,
                    "--threads", str(a.threads), "--cameras", a.cameras], check=True, capture_output=True)
    tp = time.perf_counter() - t0
    stages = json.load(open(os.path.join(out, "summary.json")))["time_s"]
    ours = evaluate(os.path.join(out, "sparse", "0"), os.path.join(ds, "gt"))
    return ours, (tp, stages["features"], stages["matching"], stages["mapping"])


def run_colmap(ds, tmp, a, fx, fy, cx, cy, matcher="exhaustive", stats=None):
    """COLMAP on the set: `matcher` is "exhaustive" or "sequential" (its video
    matcher, with its defaults); `stats`, if given, gets the best model's number of
    points and mean track length."""
    db = os.path.join(tmp, "colmap.db")
    reader = pycolmap.ImageReaderOptions()
    if not a.uncalibrated:
        reader.camera_model = "PINHOLE"
        reader.camera_params = f"{fx},{fy},{cx},{cy}"
    ext = pycolmap.FeatureExtractionOptions()
    ext.num_threads = a.threads
    ext.use_gpu = False
    mopt = pycolmap.FeatureMatchingOptions()
    mopt.num_threads = a.threads
    mopt.use_gpu = False
    camera_mode = pycolmap.CameraMode.PER_IMAGE if a.cameras == "per-image" else pycolmap.CameraMode.SINGLE
    t0 = time.perf_counter()
    pycolmap.extract_features(db, os.path.join(ds, "images"), camera_mode=camera_mode, reader_options=reader,
                              extraction_options=ext, device=pycolmap.Device.cpu)
    t1 = time.perf_counter()
    match = pycolmap.match_sequential if matcher == "sequential" else pycolmap.match_exhaustive
    match(db, matching_options=mopt, device=pycolmap.Device.cpu)
    t2 = time.perf_counter()
    popt = pycolmap.IncrementalPipelineOptions()
    popt.num_threads = a.threads
    if not a.uncalibrated:
        popt.ba_refine_focal_length = False
        popt.ba_refine_principal_point = False
        popt.ba_refine_extra_params = False
    cout = os.path.join(tmp, "colmap")
    os.makedirs(cout)
    recs = pycolmap.incremental_mapping(db, os.path.join(ds, "images"), cout, options=popt)
    t3 = time.perf_counter()
    if not recs:
        # No model at all: nothing registered.
        n_gt = len([f for f in os.listdir(os.path.join(ds, "gt")) if f.endswith(".camera")])
        nan = float("nan")
        return (0, n_gt, nan, nan, nan, nan, nan), (t3 - t0, t1 - t0, t2 - t1, t3 - t2)
    best = max(recs.values(), key=lambda r: r.num_reg_images())
    if stats is not None:
        stats.update(points=best.num_points3D(), mean_track_length=best.compute_mean_track_length())
    txt = os.path.join(tmp, "colmap_txt")
    os.makedirs(txt)
    best.write_text(txt)
    theirs = evaluate(txt, os.path.join(ds, "gt"))
    return theirs, (t3 - t0, t1 - t0, t2 - t1, t3 - t2)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--uncalibrated", action="store_true", help="no intrinsics given to either system")
    ap.add_argument("--cameras", choices=["single", "per-image"], default="single",
                    help="with --uncalibrated: one camera for all photos (the default) or one per photo, "
                         "in both systems (Parallax --cameras per-image, COLMAP CameraMode.PER_IMAGE)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="runs of each system, alternating; the fastest of each is reported (this VM's speed varies)")
    ap.add_argument("--keep", metavar="DIR", help="keep each run's output folder under DIR (for inspection)")
    a = ap.parse_args()
    ds = os.path.abspath(a.dataset)
    k = [float(v) for v in open(os.path.join(ds, "K.txt")).read().split()]
    fx, fy, cx, cy = k[0], k[4], k[2] + 0.5, k[5] + 0.5
    cam = [] if a.uncalibrated else ["--camera", f"PINHOLE:{fx},{fy},{cx},{cy}"]
    runs = {"Parallax": [], "COLMAP": []}
    for rep in range(a.repeat):
        # Alternate which system goes first.
        order = ["Parallax", "COLMAP"] if rep % 2 == 0 else ["COLMAP", "Parallax"]
        for name in order:
            with tempfile.TemporaryDirectory() as tmp:
                if name == "Parallax":
                    runs[name].append(run_parallax(ds, tmp, a, cam))
                else:
                    runs[name].append(run_colmap(ds, tmp, a, fx, fy, cx, cy))
                if a.keep:
                    dst = os.path.join(a.keep, f"{name.lower()}-{rep}")
                    shutil.rmtree(dst, ignore_errors=True)
                    shutil.copytree(tmp, dst)
    setting = "no intrinsics given" if a.uncalibrated else "known intrinsics"
    print(f"# {a.dataset}, {a.threads} threads, {setting}; COLMAP {pycolmap.__version__} CPU; "
          f"fastest of {a.repeat} alternating run(s) each")
    print("| system | total s | features s | matching s | mapping s | registered | mean centre error mm | mean rotation error deg "
          "| mean reprojection px | focal error % | principal point error px |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    best = {}
    for name in ("Parallax", "COLMAP"):
        r, st = min(runs[name], key=lambda x: x[1][0])
        best[name] = st[0]
        # eval_sfm.py gives no reprojection error or intrinsics for the models it
        # does not read (the fisheye ones): "-".
        num = lambda v, fmt, scale=1.0: "-" if v is None else format(v * scale, fmt)
        print(f"| {name} | {st[0]:.1f} | {st[1]:.1f} | {st[2]:.1f} | {st[3]:.1f} | {r[0]}/{r[1]} | {r[2] * 1e3:.2f} | {r[4]:.3f} "
              f"| {num(r[3], '.3f')} | {num(r[5], '.3f', 100)} | {num(r[6], '.2f')} |")
    for name in ("Parallax", "COLMAP"):
        print(f"{name} totals: " + ", ".join(f"{st[0]:.1f} s" for _, st in runs[name])
              + "; centre errors: " + ", ".join(f"{r[2] * 1e3:.2f} mm" for r, _ in runs[name]))
    print(f"time ratio (ours/COLMAP, fastest runs): {best['Parallax'] / best['COLMAP']:.3f}")


if __name__ == "__main__":
    main()
