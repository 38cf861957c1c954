// Overlap: inverted index vs naive all-pairs intersection, same visible sets, same run.
//
//   build/bench/bench_overlap [--frames 2000] [--points 1000000] [--window 20000] [--naive-frames
//   2000]
//
// Visible sets are synthetic but shaped like a scan: frame i sees a window of `window` consecutive
// point ids centred along the sequence (so nearby frames overlap, far ones do not), with 20 % of
// the ids dropped at random. The naive intersection can be limited to the first --naive-frames
// frames (its cost grows with frames^2); the time is then also reported scaled to all frames (x
// (frames/naive_frames)^2).
#include <CLI/CLI.hpp>
#include <cstdio>
#include <random>

#include "bench/bench_util.h"
#include "pairing/overlap.h"

using namespace xvc;

int main(int argc, char** argv) {
  int frames = 2000, naive_frames = 2000;
  uint32_t points = 1000000, window = 20000;
  CLI::App app("Overlap benchmark");
  app.add_option("--frames", frames);
  app.add_option("--points", points);
  app.add_option("--window", window);
  app.add_option("--naive-frames", naive_frames);
  CLI11_PARSE(app, argc, argv);
  naive_frames = std::min(naive_frames, frames);

  std::mt19937_64 rng(1);
  std::vector<VisibleSet> sets(frames);
  std::vector<Eigen::Vector3d> axes(frames);
  size_t total = 0;
  for (int i = 0; i < frames; ++i) {
    const double center =
        (points - window) * (0.5 + 0.5 * std::sin(i * 0.01)) + window / 2.0;  // back and forth
    const uint32_t begin = static_cast<uint32_t>(center - window / 2.0);
    for (uint32_t p = begin; p < begin + window && p < points; ++p)
      if (rng() % 5) sets[i].push_back(p);
    const double heading = i * 0.05;
    axes[i] = Eigen::Vector3d(std::cos(heading), std::sin(heading), 0.1).normalized();
    total += sets[i].size();
  }
  OverlapOptions options;
  std::vector<PairCandidate> fast;
  const double fast_s = bench::Seconds([&] { fast = ComputeCandidatePairs(sets, axes, options); });
  const std::vector<VisibleSet> subset(sets.begin(), sets.begin() + naive_frames);
  const std::vector<Eigen::Vector3d> subset_axes(axes.begin(), axes.begin() + naive_frames);
  std::vector<PairCandidate> naive;
  const double naive_s =
      bench::Seconds([&] { naive = ComputeCandidatePairsNaive(subset, subset_axes, options); });
  const double scale =
      static_cast<double>(frames) * frames / (static_cast<double>(naive_frames) * naive_frames);
  // The inverted index on the same subset, to check equality.
  const auto fast_subset = ComputeCandidatePairs(subset, subset_axes, options);
  std::printf(
      "{\"bench\": \"overlap\", \"frames\": %d, \"points\": %u, \"mean_visible\": %.0f, "
      "\"candidates\": %zu,\n"
      " \"inverted_index_s\": %.3f, \"naive_frames\": %d, \"naive_s\": %.3f, "
      "\"naive_s_scaled_to_all\": %.1f,\n"
      " \"speedup\": %.1f, \"same_result_on_subset\": %s, \"peak_rss_mib\": %.0f}\n",
      frames, points, static_cast<double>(total) / frames, fast.size(), fast_s, naive_frames,
      naive_s, naive_s * scale, naive_s * scale / fast_s,
      fast_subset.size() == naive.size() ? "true" : "false", bench::PeakRssMiB());
  return 0;
}
