#!/usr/bin/env python3
"""The whole two-view job, Parallax vs COLMAP (pycolmap, CPU), on the same two photos.

Parallax: wall time of `parallax two-view IMG1 IMG2 --camera ...` (decode, SIFT,
matching, verification with guided matching, triangulation). COLMAP: wall time of
`pycolmap.extract_features` + `pycolmap.match_exhaustive` (SIFT, matching,
geometric verification) on a folder holding the same two images, with the same
known camera, the same thread count and the same feature cap (8192).
Prints both times, their ratio, and both systems' verified inlier counts.

Usage: bash bench/setup.sh && cargo build --release &&
  bench/.venv/bin/python bench/two_view_vs_colmap.py ../shared/data/strecha/fountain-P11 [--pairs 3] [--threads 2]
"""
import argparse, json, os, shutil, sqlite3, subprocess, tempfile, time
import pycolmap

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "parallax")


def read_k(path):
    rows = [list(map(float, l.split())) for l in open(path) if l.strip()]
    return rows[0][0], rows[1][1], rows[0][2], rows[1][2]


def colmap_pair(img_dir, n1, n2, k, threads, width, height):
    with tempfile.TemporaryDirectory() as tmp:
        imgs = os.path.join(tmp, "images")
        os.makedirs(imgs)
        for n in (n1, n2):
            os.symlink(os.path.join(img_dir, n), os.path.join(imgs, n))
        db = os.path.join(tmp, "db.db")
        fx, fy, cx, cy = k
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "PINHOLE"
        # COLMAP's pixel convention has the top-left pixel centre at (0.5, 0.5).
        reader.camera_params = f"{fx},{fy},{cx + 0.5},{cy + 0.5}"
        ext = pycolmap.FeatureExtractionOptions()
        ext.num_threads = threads
        ext.use_gpu = False
        ext.sift.max_num_features = 8192
        mopt = pycolmap.FeatureMatchingOptions()
        mopt.num_threads = threads
        mopt.use_gpu = False
        t0 = time.perf_counter()
        pycolmap.extract_features(db, imgs, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                                  extraction_options=ext, device=pycolmap.Device.cpu)
        t1 = time.perf_counter()
        pycolmap.match_exhaustive(db, matching_options=mopt, device=pycolmap.Device.cpu)
        t2 = time.perf_counter()
        con = sqlite3.connect(db)
        nfeat = [r[0] for r in con.execute("SELECT rows FROM keypoints ORDER BY image_id")]
        row = con.execute("SELECT rows, config FROM two_view_geometries").fetchone()
        con.close()
        return t1 - t0, t2 - t1, nfeat, (row[0] if row else 0)


def parallax_pair(img_dir, n1, n2, k, threads, max_features):
    fx, fy, cx, cy = k
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "o.json")
        env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
        t0 = time.perf_counter()
        subprocess.run([BIN, "two-view", os.path.join(img_dir, n1), os.path.join(img_dir, n2),
                        "--camera", f"PINHOLE:{fx},{fy},{cx + 0.5},{cy + 0.5}", "--json", out,
                        "--max-features", str(max_features)],
                       check=True, capture_output=True, env=env)
        t = time.perf_counter() - t0
        j = json.load(open(out))
        return t, j


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    # COLMAP's cap of 8192 keypoint locations gives about 11.5k descriptors on these
    # photos (secondary orientations); 9800 locations give Parallax a comparable count.
    ap.add_argument("--ours-max-features", type=int, default=9800)
    a = ap.parse_args()
    img_dir = os.path.abspath(os.path.join(a.dataset, "images"))
    names = sorted(f for f in os.listdir(img_dir) if f.lower().endswith((".jpg", ".png")))
    k = read_k(os.path.join(a.dataset, "K.txt"))
    print(f"# {a.dataset}: Parallax two-view (--max-features {a.ours_max_features}) vs COLMAP {pycolmap.__version__} (CPU, max_num_features 8192), {a.threads} threads")
    print("| pair | Parallax s | COLMAP s (extract + match) | ratio | Parallax features | COLMAP features | Parallax inliers | COLMAP inliers |")
    print("|---|---|---|---|---|---|---|---|")
    ratios = []
    for i in range(min(a.pairs, len(names) - 1)):
        n1, n2 = names[i], names[i + 1]
        tp, j = parallax_pair(img_dir, n1, n2, k, a.threads, a.ours_max_features)
        te, tm, nf, ninl = colmap_pair(img_dir, n1, n2, k, a.threads, 0, 0)
        tc = te + tm
        ratios.append(tp / tc)
        print(f"| {n1}-{n2} | {tp:.2f} | {tc:.2f} ({te:.2f} + {tm:.2f}) | {tp / tc:.3f} | {j['num_features'][0]}/{j['num_features'][1]} | "
              f"{nf[0]}/{nf[1]} | {j['num_inliers']} | {ninl} |", flush=True)
    print(f"median time ratio (ours/COLMAP): {sorted(ratios)[len(ratios) // 2]:.3f}")


if __name__ == "__main__":
    main()
