#!/usr/bin/python3
"""CroCo-Stereo / CroCo-Flow in xvc against naver/croco's stereoflow code, in one run, same CPU.

  CROCO_SRC=/path/to/naver/croco bench/bench_downstream_peer.py [--preset tiny] [--task stereo]
      [--tile 352x704] [--batch 2] [--steps 2] [--image 540x960] [--overlap 0.7] [--repeat 1]
      [--omp-threads 2] [--bench build/bench/bench_downstream]

For each round: naver/croco's CroCoDownstreamBinocular with PixelwiseTaskWithDPT (its default head: feature
width 256, layer widths 96/192/384/768; the hooks xvc uses), its LaplacianLossBounded2 (stereo) or
LaplacianLossBounded (flow) and AdamW (0.9, 0.95, weight decay 0.05), on random tiles: seconds per fine-tuning
step after one warm-up step; then its tiled_pred on a random pair of --image size (one warm-up call first). Then
xvc's bench_downstream on the same preset, task, tile, batch and image. The table gives medians over --repeat
rounds and the ratio naver/croco time / xvc time (above 1: xvc is faster). naver/croco is CC BY-NC-SA 4.0: clone
it yourself; xvc does not ship it. Its dpt_block.py imports einops, which Debian does not package, and its engine
imports torchvision: stand-ins of a few lines are put on the path when they are missing.
"""
import argparse
import json
import os
import re
import subprocess
import sys
import tempfile

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# The preset dimensions of training/croco_model.cc (CrocoConfig::Preset).
PRESETS = {
    "tiny": dict(enc_embed_dim=96, enc_depth=2, enc_num_heads=3, dec_embed_dim=64, dec_depth=2, dec_num_heads=2),
    "vitb_small": dict(enc_embed_dim=768, enc_depth=12, enc_num_heads=12, dec_embed_dim=512, dec_depth=8,
                       dec_num_heads=16),
    "vitb_base": dict(enc_embed_dim=768, enc_depth=12, enc_num_heads=12, dec_embed_dim=768, dec_depth=12,
                      dec_num_heads=12),
    "vitl_base": dict(enc_embed_dim=1024, enc_depth=24, enc_num_heads=16, dec_embed_dim=768, dec_depth=12,
                      dec_num_heads=12),
}

EINOPS = """
def rearrange(x, pattern, nh, nw):
    assert pattern == 'b (nh nw) c -> b c nh nw', pattern
    return x.transpose(1, 2).reshape(x.shape[0], x.shape[2], nh, nw)
def repeat(*args, **kwargs):
    raise NotImplementedError
"""

PEER = r"""
import json, sys, time, torch
croco, shims, config, task, th, tw, batch, steps, ih, iw, overlap, threads = sys.argv[1:13]
sys.path.insert(0, croco); sys.path.append(shims)
torch.set_num_threads(int(threads))
config = json.loads(config); th, tw, batch, steps, ih, iw = map(int, (th, tw, batch, steps, ih, iw)); overlap = float(overlap)
from models.croco_downstream import CroCoDownstreamBinocular
from models.head_downstream import PixelwiseTaskWithDPT
from stereoflow.criterion import LaplacianLossBounded2, LaplacianLossBounded
from stereoflow.engine import tiled_pred
enc, dec = config['enc_depth'], config['dec_depth']
step = {8: 3, 12: 4, 24: 8}.get(dec, (dec + 2) // 3)
head = PixelwiseTaskWithDPT(hooks_idx=[enc + dec - 1 - i * step for i in range(3, -1, -1)])
head.num_channels = 2 if task == 'stereo' else 3
torch.manual_seed(0)
model = CroCoDownstreamBinocular(head, img_size=(th, tw), pos_embed='RoPE100', **config)
criterion = LaplacianLossBounded2() if task == 'stereo' else LaplacianLossBounded()
optimizer = torch.optim.AdamW(model.parameters(), lr=3e-5, betas=(0.9, 0.95), weight_decay=0.05)
c = head.num_channels - 1
img1, img2 = torch.randn(batch, 3, th, tw), torch.randn(batch, 3, th, tw)
gt = torch.randn(batch, c, th, tw) * 5
model.train()
times = []
for s in range(steps + 1):
    start = time.perf_counter()
    out = model(img1, img2)
    loss = criterion(out[:, :c], gt, out[:, c:])
    optimizer.zero_grad(); loss.backward(); optimizer.step()
    times.append(time.perf_counter() - start)
model.eval()
pair1, pair2 = torch.randn(1, 3, ih, iw), torch.randn(1, 3, ih, iw)
mode = 'conf_expsigmoid_15_3' if task == 'stereo' else 'conf_expsigmoid_10_5'
with torch.inference_mode():
    tiled_pred(model, None, pair1, pair2, None, overlap=overlap, crop=(th, tw), conf_mode=mode, with_conf=True)
    start = time.perf_counter()
    tiled_pred(model, None, pair1, pair2, None, overlap=overlap, crop=(th, tw), conf_mode=mode, with_conf=True)
    tiled = time.perf_counter() - start
print(json.dumps({"s_per_step": sum(times[1:]) / steps, "tiled_s": tiled, "loss": loss.item(), "torch": torch.__version__}))
"""

STEP_LINE = re.compile(r"finetune step: ([\d.]+) s/step.*, ([\d.]+) GFLOP/step, [\d.]+ GFLOP/s = (\d+)% of the peak")
TILED_LINE = re.compile(r"tiled inference: ([\d.]+) s for \S+, (\d+) tiles .*, ([\d.]+) GFLOP, (\d+)% of the peak")
PEAK_LINE = re.compile(r"peak ([\d.]+) GFLOP/s")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="tiny", choices=sorted(PRESETS))
    parser.add_argument("--task", default="stereo", choices=["stereo", "flow"])
    parser.add_argument("--tile", default=None, help="HxW (default 352x704 stereo, 320x384 flow)")
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--steps", type=int, default=2)
    parser.add_argument("--image", default="540x960")
    parser.add_argument("--overlap", type=float, default=0.7)
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--omp-threads", type=int, default=2, help="the peer's torch threads")
    parser.add_argument("--bench", default=os.path.join(REPO, "build", "bench", "bench_downstream"))
    args = parser.parse_args()
    croco = os.environ.get("CROCO_SRC")
    if not croco or not os.path.isfile(os.path.join(croco, "models", "croco_downstream.py")):
        sys.exit("set CROCO_SRC to a checkout of https://github.com/naver/croco (models/croco_downstream.py not found)")
    if not os.access(args.bench, os.X_OK):
        sys.exit("%s: not built (cmake --build build --target bench_downstream)" % args.bench)
    tile = args.tile or ("352x704" if args.task == "stereo" else "320x384")
    th, tw = tile.split("x")
    ih, iw = args.image.split("x")
    shims = tempfile.mkdtemp()
    with open(os.path.join(shims, "einops.py"), "w") as f:
        f.write(EINOPS)
    if subprocess.run(["/usr/bin/python3", "-c", "import torchvision"], capture_output=True).returncode != 0:
        open(os.path.join(shims, "torchvision.py"), "w").write("# stand-in: tiled_pred does not use it\n")

    def median(values):
        values = sorted(values)
        mid = len(values) // 2
        return values[mid] if len(values) % 2 else 0.5 * (values[mid - 1] + values[mid])

    rounds = []
    for _ in range(args.repeat):
        env = dict(os.environ, OMP_NUM_THREADS=str(args.omp_threads))
        peer = subprocess.run(["/usr/bin/python3", "-c", PEER, croco, shims, json.dumps(PRESETS[args.preset]),
                               args.task, th, tw, str(args.batch), str(args.steps), ih, iw, str(args.overlap),
                               str(args.omp_threads)], cwd=croco, env=env, capture_output=True, text=True)
        if peer.returncode != 0:
            sys.exit("naver/croco's side failed:\n" + peer.stderr[-3000:])
        theirs = json.loads(peer.stdout.strip().splitlines()[-1])
        ours_run = subprocess.run([args.bench, "--preset", args.preset, "--task", args.task, "--tile", tile, "--batch",
                                   str(args.batch), "--steps", str(args.steps), "--image", args.image, "--overlap",
                                   str(args.overlap)], check=True, capture_output=True, text=True)
        text = ours_run.stdout + ours_run.stderr
        step, tiled, peak = STEP_LINE.search(text), TILED_LINE.search(text), PEAK_LINE.search(text)
        if not (step and tiled and peak):
            sys.exit("bench_downstream printed no figures:\n" + text)
        peak_gflops = float(peak.group(1))
        rounds.append(dict(xvc_step=float(step.group(1)), xvc_tiled=float(tiled.group(1)), tiles=int(tiled.group(2)),
                           naver_step=theirs["s_per_step"], naver_tiled=theirs["tiled_s"], peak=peak_gflops,
                           xvc_step_share=int(step.group(3)), xvc_tiled_share=int(tiled.group(4)),
                           naver_step_share=100 * float(step.group(2)) / theirs["s_per_step"] / peak_gflops,
                           naver_tiled_share=100 * float(tiled.group(3)) / theirs["tiled_s"] / peak_gflops))
        print("round: naver/croco %.3f s/step, %.3f s tiled; xvc %.3f s/step, %.3f s tiled" % (
            theirs["s_per_step"], theirs["tiled_s"], rounds[-1]["xvc_step"], rounds[-1]["xvc_tiled"]), flush=True)
    print("| preset | task | tile | batch | naver/croco step | xvc step | ratio | image | tiles | naver/croco tiled | "
          "xvc tiled | ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    print("| %s | %s | %s | %d | %.3f s | %.3f s | %.2f× | %s | %d | %.3f s | %.3f s | %.2f× |" % (
        args.preset, args.task, tile, args.batch, median([r["naver_step"] for r in rounds]),
        median([r["xvc_step"] for r in rounds]), median([r["naver_step"] / r["xvc_step"] for r in rounds]),
        args.image, rounds[0]["tiles"], median([r["naver_tiled"] for r in rounds]),
        median([r["xvc_tiled"] for r in rounds]), median([r["naver_tiled"] / r["xvc_tiled"] for r in rounds])))
    print("(medians of %d round(s). Share of the machine's fastest product rate, %.1f GFLOP/s (the faster of "
          "torch::mm and oneDNN's sgemm, measured in xvc's process), for the same model FLOPs: step naver/croco %.0f %%, "
          "xvc %.0f %%; tiled naver/croco %.0f %%, xvc %.0f %%)" % (
              args.repeat, median([r["peak"] for r in rounds]), median([r["naver_step_share"] for r in rounds]),
              median([r["xvc_step_share"] for r in rounds]), median([r["naver_tiled_share"] for r in rounds]),
              median([r["xvc_tiled_share"] for r in rounds])))


if __name__ == "__main__":
    main()
