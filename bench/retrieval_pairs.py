#!/usr/bin/env python3
"""Pair selection by image retrieval against exhaustive matching, on one folder that
mixes every photo set in ../shared/data with a static scene (strecha-quarter
fountain-P11 and Herz-Jesus-P8, the Middlebury temple ring, the Oxford dinosaur,
five KITTI frames) plus the OpenCV chessboard photos as distractors.

    python3 bench/retrieval_pairs.py [--neighbours 10] [--threads 2] [--full-res]

Prints, per pair choice, the pairs matched, the time per stage and how many images
of each scene the models hold (one model per scene is the right answer).
"""
import argparse, json, os, shutil, subprocess, tempfile, time, collections

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "parallax")
DATA = os.path.join(ROOT, "..", "shared", "data")
SETS = {
    "fountain": "strecha-quarter/fountain-P11/images",
    "herz": "strecha-quarter/Herz-Jesus-P8/images",
    "temple": "middlebury/templeSparseRing",
    "dino": "oxford-dinosaur/images",
    "kitti": "kitti-00-first5/image_0",
    "chess": "opencv-chessboard",
}
# With --full-res: the full-resolution Strecha photos too (108 images: beyond 100,
# so `auto` selects pairs by retrieval).
FULL = {"fountainfull": "strecha/fountain-P11/images", "herzfull": "strecha/Herz-Jesus-P8/images"}


def build(folder, full=False):
    count = {}
    for scene, rel in (SETS | FULL if full else SETS).items():
        src = os.path.join(DATA, rel)
        n = 0
        for f in sorted(os.listdir(src)):
            if f.lower().endswith((".jpg", ".png")):
                shutil.copy(os.path.join(src, f), os.path.join(folder, f"{scene}_{f}"))
                n += 1
        count[scene] = n
    return count


def models(out):
    res = []
    k = 0
    while os.path.isdir(os.path.join(out, "sparse", str(k))):
        lines = [l for l in open(os.path.join(out, "sparse", str(k), "images.txt")) if not l.startswith("#")]
        names = [l.split()[-1] for l in lines[0::2]]
        res.append(dict(collections.Counter(n.split("_")[0] for n in names)))
        k += 1
    return res


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--neighbours", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--full-res", action="store_true", help="add the full-resolution Strecha photos (108 images)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        images = os.path.join(tmp, "images")
        os.makedirs(images)
        count = build(images, a.full_res)
        n = sum(count.values())
        print(f"# {n} images: " + ", ".join(f"{k} {v}" for k, v in count.items()) + f"; {a.threads} threads")
        # Features once, shared by both runs (same database copied), so the runs differ in matching only.
        base = os.path.join(tmp, "features")
        os.makedirs(base)
        t0 = time.perf_counter()
        subprocess.run([BIN, "features", images, "--database", os.path.join(base, "database.db")],
                       check=True, capture_output=True)
        print(f"features: {time.perf_counter() - t0:.1f} s")
        print("| pairs | pairs matched | matching s | mapping s | models (images per scene) |")
        print("|---|---|---|---|---|")
        for choice in ["exhaustive", f"retrieval:{a.neighbours}", f"retrieval:{a.neighbours}+transitive:{a.neighbours}", "auto"]:
            out = os.path.join(tmp, choice.replace(":", "_"))
            os.makedirs(out)
            shutil.copy(os.path.join(base, "database.db"), out)
            subprocess.run([BIN, "reconstruct", images, "-o", out, "--pairs", choice, "--threads", str(a.threads)],
                           check=True, capture_output=True)
            s = json.load(open(os.path.join(out, "summary.json")))
            ms = "; ".join(", ".join(f"{k} {v}" for k, v in sorted(m.items())) for m in models(out))
            print(f"| {choice} | {s['pair_selection']['pairs_matched']} | {s['time_s']['matching']:.1f} | "
                  f"{s['time_s']['mapping']:.1f} | {ms} |")


if __name__ == "__main__":
    main()
