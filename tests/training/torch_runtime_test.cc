#include "training/torch_runtime.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

namespace xvc {
namespace {

// The thread counts are applied (LibTorch's default here is 1 thread on 2 cores).
TEST(TorchRuntime, ConfiguresThreads) {
  ConfigureTorchThreads({/*intra_op_threads=*/2, /*blas_threads=*/1});
  EXPECT_EQ(torch::get_num_threads(), 2);
  ConfigureTorchThreads({/*intra_op_threads=*/1, /*blas_threads=*/0});
  EXPECT_EQ(torch::get_num_threads(), 1);
  const TorchThreadOptions bad{-1, 0};
  EXPECT_NE(bad.Check(), "");
}

// ./scripts/setup points Debian's libblas.so.3 alternative at OpenBLAS (5x ATLAS's matrix-product
// rate here): the BLAS LibTorch really loads must be OpenBLAS, and a product must be correct with
// it.
TEST(TorchRuntime, LoadsOpenBlas) {
  const torch::Tensor a = torch::rand({64, 32});
  const torch::Tensor b = torch::rand({32, 16});
  const torch::Tensor c = torch::mm(a, b);
  const torch::Tensor reference = (a.unsqueeze(2) * b.unsqueeze(0)).sum(1);
  EXPECT_TRUE(torch::allclose(c, reference, 1e-4, 1e-5));
  EXPECT_EQ(BlasKind(), "openblas")
      << "loaded BLAS: " << LoadedBlasLibrary() << " (run ./scripts/setup, which selects OpenBLAS)";
  EXPECT_GT(MeasureMatmulGflops(256, 3), 1.0);
}

}  // namespace
}  // namespace xvc
