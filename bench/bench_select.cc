// Greedy diverse selection at 1M and 10M candidate pairs: time should grow about linearly (P log
// P).
//
//   build/bench/bench_select [--pairs 1000000 --pairs 10000000] [--images-per-pair 0.1]
#include <CLI/CLI.hpp>
#include <cstdio>
#include <random>

#include "bench/bench_util.h"
#include "pairing/select.h"

using namespace xvc;

int main(int argc, char** argv) {
  std::vector<long> sizes = {1000000, 10000000};
  double images_per_pair = 0.02;
  CLI::App app("Selection benchmark");
  app.add_option("--pairs", sizes);
  app.add_option("--images-per-pair", images_per_pair,
                 "Images = pairs * this (neighbourhood density)");
  CLI11_PARSE(app, argc, argv);
  double first_rate = 0;
  for (long num_pairs : sizes) {
    const uint32_t num_images = static_cast<uint32_t>(num_pairs * images_per_pair);
    std::mt19937_64 rng(7);
    std::uniform_real_distribution<float> uniform(0, 1);
    std::vector<PairCandidate> pairs;
    pairs.reserve(num_pairs);
    // Pairs between nearby images (like a scan): j within 100 of i.
    while (static_cast<long>(pairs.size()) < num_pairs) {
      const uint32_t i = rng() % num_images;
      const uint32_t j = std::min<uint32_t>(num_images - 1, i + 1 + rng() % 100);
      if (i == j) continue;
      const float iou = uniform(rng);
      pairs.push_back({i, j, iou, 0, iou * uniform(rng)});
    }
    SelectionOptions options;
    std::vector<size_t> selected;
    const double seconds =
        bench::Seconds([&] { selected = SelectDiversePairs(num_images, pairs, options); });
    const double rate = num_pairs / seconds;
    if (first_rate == 0) first_rate = rate;
    std::printf(
        "{\"bench\": \"select\", \"pairs\": %ld, \"images\": %u, \"selected\": %zu, \"seconds\": "
        "%.3f, "
        "\"mpairs_per_s\": %.2f, \"rate_vs_first\": %.2f, \"peak_rss_mib\": %.0f}\n",
        num_pairs, num_images, selected.size(), seconds, rate / 1e6, rate / first_rate,
        bench::PeakRssMiB());
  }
  return 0;
}
