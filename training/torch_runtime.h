#pragma once
// LibTorch process set-up: thread counts and which BLAS the process really loaded.
//
// Debian's libtorch calls the system BLAS through the libblas.so.3 alternative (OpenBLAS or ATLAS,
// whichever is selected). On a 2-core machine the choice and the split between OpenMP (ATen's
// intra-op pool) and OpenBLAS's own threads changes a training step by several times
// (docs/benchmarks.md), and LibTorch defaults to one thread there. Every xvc binary that runs
// LibTorch calls ConfigureTorchThreads first.

#include <string>

namespace xvc {

struct TorchThreadOptions {
  int intra_op_threads = 0;  // ATen/OpenMP threads; 0 = all cores
  // OpenBLAS's own pool; 0 = all cores. A plain fp32 product runs on these threads only: on 2 cores
  // n=1024 reached 190 GFLOP/s with 2 OpenBLAS threads and 101 with 1 (docs/benchmarks.md). The
  // split that is best for a whole training step is measured by the trainer's benchmark.
  int blas_threads = 0;

  std::string Check() const;
};

// Applies the options: torch::set_num_threads and, when OpenBLAS is loaded,
// openblas_set_num_threads.
void ConfigureTorchThreads(const TorchThreadOptions& options);

// The real file behind the BLAS the process loaded (symlinks resolved), e.g.
// "/usr/lib/x86_64-linux-gnu/openblas-pthread/libblas.so.3", or "" when none is mapped yet.
std::string LoadedBlasLibrary();

// "openblas", "atlas", "reference" or "unknown", from LoadedBlasLibrary().
std::string BlasKind();

// Measured rate of a square fp32 matrix product of size n (GFLOP/s, best of `repeats`).
double MeasureMatmulGflops(int n, int repeats);

}  // namespace xvc
