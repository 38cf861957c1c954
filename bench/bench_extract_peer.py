#!/usr/bin/python3
"""Crop extraction against naver/croco's extractor, in one run, on the same crops_release.txt.

  bench/bench_extract_peer.py bench [--input photos|photos-1600] [--repeat 3] [--threads 2]
      Builds a crops_release.txt over the bundled real photos (tests/fixtures/real-photos: 10 photos of
      about 1000x700, every one of their 45 pairs, 8 crops each), then alternates naver/croco's
      datasets/crops/extract_crops_from_images.py (from a checkout named by CROCO_SRC) and
      xvc-import-crops + xvc-extract on it, best and median of --repeat each, and compares every crop
      xvc wrote with the one naver/croco wrote (mean absolute difference in grey levels). Without
      CROCO_SRC the peer is this file's own PIL implementation of naver/croco's documented method
      (crop, resize with Lanczos when the area shrinks by more than 4x else bicubic, quarter turns;
      PIL's default JPEG quality), timed single-threaded, which is only a stand-in.
      photos-1600: the same photos enlarged to 1600 px on the long side (MegaDepth's size) with crops
      of at least 0.75 of the short side, so that every image decodes at half size.
  bench/bench_extract_peer.py make-crops --root R --out crops_release.txt [--large-share 0.5] [--seed 0]
  bench/bench_extract_peer.py compare --catalogue C --root R [--max-mean 2.0]
      Compares the crops a catalogue records as extracted with the PIL reference; prints the figures
      and exits 1 when the mean over crops exceeds --max-mean (tests/stages/real_photos_test).
"""
import argparse
import glob
import os
import random
import shutil
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
from PIL import Image

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PHOTOS = os.path.join(REPO, "tests", "fixtures", "real-photos", "megadepth-layout", "0001", "images")


def snap_rotation(rotation):
    """naver/croco's rule: |rotation| <= 60 is no rotation, else the nearest quarter turn."""
    if -60 <= rotation <= 60:
        return 0
    return (round(rotation / 90) % 4) * 90


def reference_crop(image, rect, rotation, size=256):
    """The method naver/croco documents for its crops, in PIL: rect = (left, top, right, bottom)."""
    cut = image.crop(rect)
    area = cut.size[0] * cut.size[1]
    method = Image.LANCZOS if area > 4 * size * size else Image.BICUBIC
    cut = cut.resize((size, size), resample=method)
    turn = {90: Image.ROTATE_90, 180: Image.ROTATE_180, 270: Image.ROTATE_270}.get(snap_rotation(rotation))
    return cut.transpose(turn) if turn is not None else cut


def make_crops(root, out, crops_per_pair=8, large_share=0.0, seed=0, min_share=0.25, max_share=0.5):
    """Every pair of the images under root, crops_per_pair random crops each. Images are drawn as
    'large' with probability large_share: all their crops are then >= 0.75 of the short side (and
    >= 2 x 256 px where the image allows), so that xvc may decode them at reduced size."""
    rng = random.Random(seed)
    names = sorted(os.path.relpath(p, root) for p in glob.glob(os.path.join(root, "*.jpg")))
    sizes = {n: Image.open(os.path.join(root, n)).size for n in names}
    large = {n: rng.random() < large_share for n in names}

    def rect(name):
        w, h = sizes[name]
        short = min(w, h)
        lo, hi = (0.75, 0.95) if large[name] else (min_share, max_share)
        side = int(short * rng.uniform(lo, hi))
        left, top = rng.randrange(0, w - side + 1), rng.randrange(0, h - side + 1)
        return left, left + side, top, top + side

    lines = ["# crops_release.txt over %d photos (bench/bench_extract_peer.py, seed %d)" % (len(names), seed)]
    count = 0
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            rotation = rng.choice([0, 0, 0, 90, -90, 180])
            lines.append("%s, %s, %d" % (names[a], names[b], rotation))
            for _ in range(crops_per_pair):
                l1, r1, t1, b1 = rect(names[a])
                l2, r2, t2, b2 = rect(names[b])
                lines.append(", ".join(str(v) for v in (l1, r1, t1, b1, l2, r2, t2, b2)))
                count += 1
    with open(out, "w") as f:
        f.write("\n".join(lines) + "\n")
    return count


def read_crops_release(path):
    pairs = []
    for line in open(path).read().splitlines():
        if line.startswith("#"):
            continue
        fields = line.split(", ")
        if len(fields) < 8:
            pairs.append((fields[0], fields[1], int(fields[2]), []))
        else:
            l1, r1, t1, b1, l2, r2, t2, b2 = map(int, fields)
            pairs[-1][3].append(((l1, t1, r1, b1), (l2, t2, r2, b2)))
    return pairs


def reference_extract(crops_file, root, out, size=256):
    """The stand-in peer: one process, each pair's two images decoded once (as naver/croco does)."""
    os.makedirs(out, exist_ok=True)
    k = 0
    for im1, im2, rotation, crops in read_crops_release(crops_file):
        a = Image.open(os.path.join(root, im1)).convert("RGB")
        b = Image.open(os.path.join(root, im2)).convert("RGB")
        for rect1, rect2 in crops:
            reference_crop(a, rect1, 0, size).save(os.path.join(out, "%x_1.jpg" % k))
            reference_crop(b, rect2, rotation, size).save(os.path.join(out, "%x_2.jpg" % k))
            k += 1


def xvc_crops(catalogue):
    """(image1, image2, rect1, rect2, rotation, path1, path2) of every extracted crop; paths
    resolved against the catalogue's folder."""
    db = sqlite3.connect("file:%s?mode=ro" % catalogue, uri=True)
    rows = db.execute(
        "SELECT a.path, b.path, c.l1, c.t1, c.r1, c.b1, c.l2, c.t2, c.r2, c.b2, c.rotation, c.path1, c.path2 "
        "FROM crops c JOIN pairs p USING (pair_id) JOIN images a ON a.image_id = p.image1_id "
        "JOIN images b ON b.image_id = p.image2_id LEFT JOIN crop_pairs cp ON cp.pair_id = c.pair_id "
        "WHERE c.path1 IS NOT NULL AND COALESCE(cp.reversed, 0) = 0").fetchall()
    folder = os.path.dirname(os.path.abspath(catalogue))
    out = []
    for r in rows:
        p1, p2 = (p if os.path.isabs(p) else os.path.join(folder, p) for p in r[11:13])
        out.append((r[0], r[1], tuple(r[2:6]), tuple(r[6:10]), r[10], p1, p2))
    return out


def mad(path, expected):
    a = np.asarray(Image.open(path).convert("RGB"), dtype=np.int16)
    return float(np.abs(a - np.asarray(expected, dtype=np.int16)).mean())


def compare_with_reference(catalogue, root, size=256):
    """Mean absolute difference (grey levels) of each extracted crop with the PIL reference cut
    from the same full-resolution image."""
    cache, values = {}, []
    for im1, im2, rect1, rect2, rotation, p1, p2 in xvc_crops(catalogue):
        for name, rect, turn, path in ((im1, rect1, 0, p1), (im2, rect2, rotation, p2)):
            if name not in cache:
                cache[name] = Image.open(os.path.join(root, name)).convert("RGB")
            values.append(mad(path, reference_crop(cache[name], rect, turn, size)))
    return values


def compare_with_naver(catalogue, crops_file, naver_out):
    """naver/croco numbers its crops in file order (hex pair paths under nested folders); map each
    xvc crop to its number by (images, rectangles) and compare the files."""
    number, k = {}, 0
    for im1, im2, _, crops in read_crops_release(crops_file):
        for rect1, rect2 in crops:
            number.setdefault((im1, im2, rect1, rect2), k)
            k += 1
    files = {}
    for path in glob.glob(os.path.join(naver_out, "**", "*_1.jpg"), recursive=True):
        stem = os.path.relpath(path, naver_out)[: -len("_1.jpg")]
        files[int(stem.split("/")[-1], 16)] = os.path.join(naver_out, stem)
    values = []
    for im1, im2, rect1, rect2, _, p1, p2 in xvc_crops(catalogue):
        stem = files[number[(im1, im2, rect1, rect2)]]
        for mine, theirs in ((p1, stem + "_1.jpg"), (p2, stem + "_2.jpg")):
            values.append(mad(mine, np.asarray(Image.open(theirs).convert("RGB"))))
    return values


def summary(values):
    return "%d crops, mean absolute difference %.2f grey levels (median %.2f, max %.2f)" % (
        len(values), statistics.mean(values), statistics.median(values), max(values))


def enlarge_photos(out, long_side=1600):
    os.makedirs(out, exist_ok=True)
    for path in sorted(glob.glob(os.path.join(PHOTOS, "*.jpg"))):
        image = Image.open(path).convert("RGB")
        factor = long_side / max(image.size)
        size = (round(image.size[0] * factor), round(image.size[1] * factor))
        image.resize(size, resample=Image.LANCZOS).save(os.path.join(out, os.path.basename(path)), quality=95)
    return out


def timed(command, env=None):
    start = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    return time.perf_counter() - start


def bench(args):
    bin_dir = args.bin or os.path.join(REPO, "build", "bin")
    croco = os.environ.get("CROCO_SRC")
    naver_script = os.path.join(croco, "datasets", "crops", "extract_crops_from_images.py") if croco else None
    if naver_script and not os.path.isfile(naver_script):
        sys.exit("CROCO_SRC=%s has no datasets/crops/extract_crops_from_images.py" % croco)
    work = tempfile.mkdtemp(prefix="xvc-bench-extract-")
    try:
        if args.input == "photos-1600":
            root = enlarge_photos(os.path.join(work, "photos"))
            count = make_crops(root, os.path.join(work, "crops_release.txt"), large_share=1.0)
        else:
            root = PHOTOS
            count = make_crops(root, os.path.join(work, "crops_release.txt"))
        crops_file = os.path.join(work, "crops_release.txt")
        base = os.path.join(work, "base.sqlite")
        subprocess.run([os.path.join(bin_dir, "xvc-import-crops"), "--catalogue", base, "--crops", crops_file,
                        "--dataset", "bench", "--root", root, "--log-level", "warn"], check=True)
        peer_times, xvc_times = [], []
        for run in range(args.repeat):
            peer_out = os.path.join(work, "peer-%d" % run)
            if naver_script:
                peer_times.append(timed(["/usr/bin/python3", naver_script, "--crops", crops_file, "--root-dir", root,
                                         "--output-dir", peer_out, "--nthread", str(args.threads)]))
            else:
                start = time.perf_counter()
                reference_extract(crops_file, root, peer_out)
                peer_times.append(time.perf_counter() - start)
            catalogue = os.path.join(work, "run-%d" % run, "catalogue.sqlite")
            os.makedirs(os.path.dirname(catalogue))
            shutil.copy(base, catalogue)
            xvc_times.append(timed([os.path.join(bin_dir, "xvc-extract"), "--catalogue", catalogue,
                                    "--out", os.path.join(os.path.dirname(catalogue), "crops"),
                                    "--threads", str(args.threads), "--log-level", "warn"]
                                   + (["--full-decode"] if args.full_decode else [])))
        values = (compare_with_naver(catalogue, crops_file, peer_out) if naver_script
                  else compare_with_reference(catalogue, root))
        peer = "naver/croco extract_crops_from_images.py --nthread %d" % args.threads if naver_script \
            else "PIL reference of naver/croco's method, 1 thread (stand-in: set CROCO_SRC)"
        print("input: %s, %d crop pairs (%d files) from %d photos" % (
            args.input, count, 2 * count, len(glob.glob(os.path.join(root, "*.jpg")))))
        print("peer: %s: best %.3f s, median %.3f s" % (peer, min(peer_times), statistics.median(peer_times)))
        print("xvc-extract --threads %d%s: best %.3f s, median %.3f s" % (
            args.threads, " --full-decode" if args.full_decode else "", min(xvc_times), statistics.median(xvc_times)))
        print("speed-up (peer / xvc): best %.2fx, median %.2fx" % (
            min(peer_times) / min(xvc_times), statistics.median(peer_times) / statistics.median(xvc_times)))
        print("pixels against the peer's files: " + summary(values))
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
        else:
            print("kept", work)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    b = commands.add_parser("bench")
    b.add_argument("--input", choices=["photos", "photos-1600"], default="photos")
    b.add_argument("--repeat", type=int, default=3)
    b.add_argument("--threads", type=int, default=2)
    b.add_argument("--bin", help="folder of the xvc binaries (default build/bin)")
    b.add_argument("--keep", action="store_true", help="keep the work folder")
    b.add_argument("--full-decode", action="store_true", help="pass --full-decode to xvc-extract")
    m = commands.add_parser("make-crops")
    m.add_argument("--root", required=True)
    m.add_argument("--out", required=True)
    m.add_argument("--large-share", type=float, default=0.0)
    m.add_argument("--seed", type=int, default=0)
    c = commands.add_parser("compare")
    c.add_argument("--catalogue", required=True)
    c.add_argument("--root", required=True)
    c.add_argument("--max-mean", type=float, default=2.0)
    args = parser.parse_args()
    if args.command == "bench":
        bench(args)
    elif args.command == "make-crops":
        print(make_crops(args.root, args.out, large_share=args.large_share, seed=args.seed), "crop pairs")
    else:
        values = compare_with_reference(args.catalogue, args.root)
        print(summary(values))
        if not values or statistics.mean(values) > args.max_mean:
            sys.exit(1)


if __name__ == "__main__":
    main()
