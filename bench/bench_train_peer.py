#!/usr/bin/python3
"""A CroCo v2 training step in xvc against the same step in naver/croco's PyTorch code, in one run.

  CROCO_SRC=/path/to/naver/croco bench/bench_train_peer.py [--preset vitb_small] [--batch 8 16]
      [--steps 2] [--repeat 1] [--omp-threads 1] [--blas-threads 2]
      [--bench-train build/bench/bench_train]

For each preset and batch: naver/croco's CroCoNet (RoPE100, the preset's dimensions) with MaskedMSE
(normalised pixels) and AdamW (betas 0.9/0.95, weight decay 0.05) on synthetic 224x224 pairs, in
Debian's python3-torch, in a fresh process with the given OpenMP/OpenBLAS thread split (set before
torch loads); then xvc's `bench_train --no-reference` on the same preset and batch. Both report
seconds per step after one warm-up step, and the share of their own process's matrix-product peak
(best of 2048^2 and 3072^2 fp32 products into a preallocated output) that the step's model FLOPs
reach. The FLOPs per step are bench_train's count from the architecture, the same for both. With
--repeat N the pair of processes runs N times in turn and the table gives medians (the ratio is the
median of the N per-round ratios): on a noisy machine one round can be off by 20 %.
naver/croco is CC BY-NC-SA 4.0: clone it yourself; xvc does not ship it.
"""
import argparse
import json
import os
import re
import subprocess
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# The preset dimensions of training/croco_model.cc (CrocoConfig::Preset).
PRESETS = {
    "vitb_small": dict(enc_embed_dim=768, enc_depth=12, enc_num_heads=12, dec_embed_dim=512, dec_depth=8,
                       dec_num_heads=16),
    "vitb_base": dict(enc_embed_dim=768, enc_depth=12, enc_num_heads=12, dec_embed_dim=768, dec_depth=12,
                      dec_num_heads=12),
    "tiny": dict(enc_embed_dim=96, enc_depth=2, enc_num_heads=3, dec_embed_dim=64, dec_depth=2, dec_num_heads=2),
}

PEER = r"""
import json, sys, time, torch
sys.path.insert(0, sys.argv[1])
from models.croco import CroCoNet
from models.criterion import MaskedMSE
config, batch, steps, threads = json.loads(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
torch.set_num_threads(threads)
def peak():
    best = 0.0
    for n in (2048, 3072):
        a, b, out = torch.randn(n, n), torch.randn(n, n), torch.empty(n, n)
        torch.mm(a, b, out=out)
        for _ in range(3):
            start = time.perf_counter(); torch.mm(a, b, out=out); s = time.perf_counter() - start
            best = max(best, 2 * n ** 3 / s / 1e9)
    return best
before = peak()
torch.manual_seed(0)
model = CroCoNet(pos_embed='RoPE100', **config)
criterion = MaskedMSE(norm_pix_loss=True)
optimizer = torch.optim.AdamW(model.parameters(), lr=1.5e-4, betas=(0.9, 0.95), weight_decay=0.05)
image1, image2 = torch.randn(batch, 3, 224, 224), torch.randn(batch, 3, 224, 224)
times = []
for step in range(steps + 1):
    start = time.perf_counter()
    out, mask, target = model(image1, image2)
    loss = criterion(out, mask, target)
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    times.append(time.perf_counter() - start)
print(json.dumps({"s_per_step": sum(times[1:]) / steps, "fastest": min(times[1:]), "loss": loss.item(),
                  "peak": max(before, peak()), "torch": torch.__version__}))
"""

XVC_LINE = re.compile(r"^(\S+) batch (\d+) xvc: ([\d.]+) s/step, .*?, ([\d.]+) model GFLOP/step, ([\d.]+) GFLOP/s "
                      r"= (\d+)% of the GEMM peak \(fastest step ([\d.]+) s\)")
PEAK_LINE = re.compile(r"^GEMM peak ([\d.]+) GFLOP/s \(the faster")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", nargs="+", default=["vitb_small"], choices=sorted(PRESETS))
    parser.add_argument("--batch", nargs="+", type=int, default=[8, 16])
    parser.add_argument("--steps", type=int, default=2, help="timed steps after one warm-up step")
    parser.add_argument("--repeat", type=int, default=1, help="rounds of (naver/croco, xvc) per configuration")
    parser.add_argument("--omp-threads", type=int, default=1, help="the peer's torch (OpenMP) threads")
    parser.add_argument("--blas-threads", type=int, default=2, help="the peer's OpenBLAS threads")
    parser.add_argument("--bench-train", default=os.path.join(REPO, "build", "bench", "bench_train"))
    args = parser.parse_args()
    croco = os.environ.get("CROCO_SRC")
    if not croco or not os.path.isfile(os.path.join(croco, "models", "croco.py")):
        sys.exit("set CROCO_SRC to a checkout of https://github.com/naver/croco (models/croco.py not found)")
    if not os.access(args.bench_train, os.X_OK):
        sys.exit("%s: not built (cmake --build build --target bench_train)" % args.bench_train)
    if args.repeat < 1:
        sys.exit("--repeat must be >= 1")

    def median(values):
        values = sorted(values)
        mid = len(values) // 2
        return values[mid] if len(values) % 2 else 0.5 * (values[mid - 1] + values[mid])

    rows = []
    for preset in args.preset:
        for batch in args.batch:
            rounds = []
            for round_index in range(args.repeat):
                env = dict(os.environ, OMP_NUM_THREADS=str(args.omp_threads),
                           OPENBLAS_NUM_THREADS=str(args.blas_threads))
                peer = subprocess.run(["/usr/bin/python3", "-c", PEER, croco, json.dumps(PRESETS[preset]),
                                       str(batch), str(args.steps), str(args.omp_threads)],
                                      cwd=croco, env=env, check=True, capture_output=True, text=True)
                theirs = json.loads(peer.stdout.strip().splitlines()[-1])
                ours_run = subprocess.run([args.bench_train, "--preset", preset, "--batch", str(batch), "--steps",
                                           str(args.steps), "--no-reference"], check=True, capture_output=True,
                                          text=True)
                ours, xvc_peak = None, None
                for line in ours_run.stdout.splitlines() + ours_run.stderr.splitlines():
                    if m := XVC_LINE.match(line):
                        ours = m
                    if m := PEAK_LINE.match(line):
                        xvc_peak = float(m.group(1))
                if ours is None or xvc_peak is None:
                    sys.exit("could not read bench_train's output:\n" + ours_run.stdout + ours_run.stderr)
                gflop = float(ours.group(4))
                xvc_s = float(ours.group(3))
                peer_s = theirs["s_per_step"]
                peer_share = 100 * gflop / peer_s / theirs["peak"]
                rounds.append(dict(peer_s=peer_s, peer_share=peer_share, xvc_s=xvc_s, xvc_share=int(ours.group(6)),
                                   ratio=peer_s / xvc_s))
                print("%s batch %d round %d: naver/croco (torch %s, %d OpenMP + %d OpenBLAS threads) %.2f s/step "
                      "(fastest %.2f), %.0f %% of its torch.mm peak %.1f GFLOP/s; xvc %.2f s/step (fastest %.2f), "
                      "%d %% of the GEMM peak %.1f GFLOP/s (torch::mm or oneDNN); %.1f model GFLOP/step; xvc is %.2fx as fast"
                      % (preset, batch, round_index + 1, theirs["torch"], args.omp_threads, args.blas_threads,
                         peer_s, theirs["fastest"], peer_share, theirs["peak"], xvc_s, float(ours.group(7)),
                         int(ours.group(6)), xvc_peak, gflop, peer_s / xvc_s), flush=True)
            rows.append((preset, batch, median([r["peer_s"] for r in rounds]),
                         median([r["peer_share"] for r in rounds]), median([r["xvc_s"] for r in rounds]),
                         median([r["xvc_share"] for r in rounds]), median([r["ratio"] for r in rounds]),
                         min(r["ratio"] for r in rounds), max(r["ratio"] for r in rounds), len(rounds)))
    print("\n| preset | batch | rounds | naver/croco s/step | its share of mm peak | xvc s/step | "
          "xvc share of the GEMM peak | xvc / naver (median of rounds) | range |\n|---|---|---|---|---|---|---|---|---|")
    for preset, batch, peer_s, peer_share, xvc_s, xvc_share, ratio, low, high, n in rows:
        print("| %s | %d | %d | %.2f | %.0f %% | %.2f | %.0f %% | %.2fx | %.2f-%.2fx |"
              % (preset, batch, n, peer_s, peer_share, xvc_s, xvc_share, ratio, low, high))

if __name__ == "__main__":
    main()
