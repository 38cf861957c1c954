// Which BLAS LibTorch loaded, and the fp32 matrix-product rate under each thread split.
//
//   build/bench/bench_blas                                        # the system's libblas.so.3
//   alternative LD_LIBRARY_PATH=/usr/lib/x86_64-linux-gnu/atlas build/bench/bench_blas   # ATLAS in
//   the same session
#include <torch/torch.h>

#include <cstdio>

#include "training/torch_runtime.h"

using namespace xvc;

int main() {
  MeasureMatmulGflops(64, 1);  // loads the BLAS
  std::printf(
      "{\"bench\": \"blas\", \"library\": \"%s\", \"kind\": \"%s\", \"default_torch_threads\": "
      "%d}\n",
      LoadedBlasLibrary().c_str(), BlasKind().c_str(), torch::get_num_threads());
  for (const auto& [omp, blas] : std::vector<std::pair<int, int>>{{1, 1}, {2, 1}, {1, 2}, {2, 2}}) {
    ConfigureTorchThreads({omp, blas});
    for (int n : {256, 1024, 2048}) {
      std::printf(
          "{\"bench\": \"blas\", \"kind\": \"%s\", \"torch_threads\": %d, \"blas_threads\": %d, "
          "\"n\": %d, "
          "\"gflops\": %.1f}\n",
          BlasKind().c_str(), omp, blas, n, MeasureMatmulGflops(n, n >= 2048 ? 3 : 10));
    }
  }
  return 0;
}
