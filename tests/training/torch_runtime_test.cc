#include "training/torch_runtime.h"

#include <gtest/gtest.h>
#include <sys/wait.h>
#include <torch/torch.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>
#include <tuple>

#include "training/distributed.h"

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

// A matrix product is right with the BLAS this process loaded (the test binary does not re-execute
// itself, so this is the system's libblas.so.3 alternative), and the rate is measured.
TEST(TorchRuntime, MatrixProductIsRightWithTheLoadedBlas) {
  const torch::Tensor a = torch::rand({64, 32});
  const torch::Tensor b = torch::rand({32, 16});
  const torch::Tensor c = torch::mm(a, b);
  const torch::Tensor reference = (a.unsqueeze(2) * b.unsqueeze(0)).sum(1);
  EXPECT_TRUE(torch::allclose(c, reference, 1e-4, 1e-5));
  EXPECT_FALSE(LoadedBlasLibrary().empty());
  EXPECT_GT(MeasureMatmulGflops(256, 3), 1.0) << "loaded BLAS: " << LoadedBlasLibrary();
}

// Helper for the next test: in the re-executed process, writes the thread-wait variables it sees.
TEST(TorchRuntime, WritesThreadEnvironmentForTheReexecTest) {
  const char* out = std::getenv("XVC_TEST_THREAD_ENV_OUT");
  if (out == nullptr) GTEST_SKIP() << "run by ThreadWaitEnvironmentReexecutes only";
  auto value = [](const char* name) {
    const char* v = std::getenv(name);
    return std::string(v ? v : "unset");
  };
  std::ofstream(out) << value("OPENBLAS_THREAD_TIMEOUT") << " " << value("GOMP_SPINCOUNT") << " "
                     << value("XVC_THREAD_ENVIRONMENT") << " " << BlasKind();
}

// Helper for the next test: the program whose main calls EnsureThreadWaitEnvironment, re-executed
// into the writer above.
TEST(TorchRuntime, ReexecChildForTheTest) {
  const char* out = std::getenv("XVC_TEST_THREAD_ENV_OUT");
  if (out == nullptr) GTEST_SKIP() << "run by ThreadWaitEnvironmentReexecutes only";
  std::string self = std::filesystem::read_symlink("/proc/self/exe").string();
  std::string filter = "--gtest_filter=TorchRuntime.WritesThreadEnvironmentForTheReexecTest";
  char* argv[] = {self.data(), filter.data(), nullptr};
  EnsureThreadWaitEnvironment(argv);
  std::ofstream(out) << "not re-executed";
}

// EnsureThreadWaitEnvironment re-executes the program with the missing settings (the libraries
// read them at load time), keeps a value the user exported, and does nothing once marked.
TEST(TorchRuntime, ThreadWaitEnvironmentReexecutes) {
  const std::string out = ::testing::TempDir() + "/xvc_thread_env.txt";
  const std::string self = std::filesystem::read_symlink("/proc/self/exe").string();
  auto run_child = [&](const std::string& extra_env) {
    std::remove(out.c_str());
    const std::string command =
        "env -u OPENBLAS_THREAD_TIMEOUT -u GOMP_SPINCOUNT -u XVC_THREAD_ENVIRONMENT " + extra_env +
        " XVC_TEST_THREAD_ENV_OUT=" + out + " " + self +
        " --gtest_filter=TorchRuntime.ReexecChildForTheTest > /dev/null 2>&1";
    EXPECT_EQ(std::system(command.c_str()), 0) << command;
    std::ifstream in(out);
    return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  };
  ASSERT_FALSE(OpenBlasLibraryDirectory().empty())
      << "Debian's libopenblas0-pthread is not installed (./scripts/setup installs it)";
  // Whatever the system-wide libblas.so.3 alternative selects, the re-executed process loads
  // OpenBLAS; XVC_BLAS=system keeps the system's choice (the same BLAS this process loaded).
  EXPECT_EQ(run_child(""), "1 10000 1 openblas");
  EXPECT_EQ(run_child("OPENBLAS_THREAD_TIMEOUT=7"), "7 10000 1 openblas")
      << "the user's value wins";
  EXPECT_EQ(run_child("XVC_BLAS=system"), "1 10000 1 " + BlasKind());
  EXPECT_EQ(run_child("XVC_THREAD_ENVIRONMENT=1"), "not re-executed");
  // A user (or the alternative) pointing at ATLAS: xvc's processes still take OpenBLAS, unless
  // told.
  const std::string atlas =
      std::filesystem::path(OpenBlasLibraryDirectory()).parent_path().string() + "/atlas";
  if (std::filesystem::exists(atlas + "/libblas.so.3")) {
    EXPECT_EQ(run_child("LD_LIBRARY_PATH=" + atlas), "1 10000 1 openblas");
    EXPECT_EQ(run_child("XVC_BLAS=system LD_LIBRARY_PATH=" + atlas), "1 10000 1 atlas");
  }
}

// The caching allocator hands a freed large block to the next request of its size class (no
// new mapping), keeps small ones on malloc, computes right through both, respects its bound, and
// switches back to LibTorch's default allocator.
TEST(TorchRuntime, CachingAllocatorReusesLargeBlocks) {
  CachingAllocatorOptions options;
  options.max_cached_bytes = size_t{64} << 20;
  UseCachingCpuAllocator(true, options);
  ReleaseCachedCpuMemory();
  const CachingAllocatorStats start = CachingCpuAllocatorStats();
  void* first = nullptr;
  {
    const torch::Tensor a = torch::full({1000, 2000}, 2.0f);  // 8 MB
    first = a.data_ptr();
    EXPECT_EQ(reinterpret_cast<uintptr_t>(first) % 64, 0u);
    EXPECT_EQ(CachingCpuAllocatorStats().bytes_in_use - start.bytes_in_use, size_t{8} << 20)
        << "8 MB + header rounds up to four 2 MiB pages";
  }
  EXPECT_EQ(CachingCpuAllocatorStats().bytes_cached, size_t{8} << 20);
  const torch::Tensor b = torch::ones({1000, 1999});  // same size class
  EXPECT_EQ(b.data_ptr(), first);
  const torch::Tensor c = b * 3 + torch::ones({1000, 1999});
  EXPECT_EQ(c.sum().item<double>(), 4.0 * 1000 * 1999);
  const torch::Tensor small = torch::arange(100).to(torch::kFloat32);  // malloc'ed
  EXPECT_EQ(small.sum().item<float>(), 4950.0f);
  CachingAllocatorStats now = CachingCpuAllocatorStats();
  EXPECT_EQ(now.hits - start.hits, 1);
  EXPECT_GE(now.misses - start.misses, 2);
  // Over the 64 MiB bound: freed blocks beyond it go back to the kernel.
  {
    std::vector<torch::Tensor> many;
    for (int i = 0; i < 10; ++i) many.push_back(torch::empty({int64_t{10} << 20}));  // 40 MB
  }
  now = CachingCpuAllocatorStats();
  EXPECT_LE(now.bytes_cached, options.max_cached_bytes);
  ReleaseCachedCpuMemory();
  EXPECT_EQ(CachingCpuAllocatorStats().bytes_cached, 0u);
  UseCachingCpuAllocator(false);
  const CachingAllocatorStats before_default = CachingCpuAllocatorStats();
  const torch::Tensor d = torch::ones({int64_t{4} << 20});
  EXPECT_EQ(d.sum().item<double>(), double{int64_t{4} << 20});
  EXPECT_EQ(CachingCpuAllocatorStats().misses, before_default.misses) << "default allocator back";
  EXPECT_EQ(CachingCpuAllocatorStats().bytes_in_use, before_default.bytes_in_use);
  EXPECT_THROW(UseCachingCpuAllocator(true, CachingAllocatorOptions{1, 0}), std::invalid_argument);
}

// glibc accepts the loader's malloc thresholds (the effect is measured by bench_train).
TEST(TorchRuntime, TunesMallocForImageBuffers) {
#if defined(__SANITIZE_ADDRESS__)
  GTEST_SKIP() << "AddressSanitizer replaces glibc's malloc: mallopt has no thresholds to set";
#endif
  EXPECT_TRUE(TuneMallocForImageBuffers());
  EXPECT_TRUE(TuneMallocForImageBuffers());  // once; the second call reports the first
}

// Slurm's hostlist syntax: the first host of a node list.
TEST(Distributed, FirstHostOfSlurmNodeLists) {
  using croco::FirstHostOfNodeList;
  EXPECT_EQ(FirstHostOfNodeList("gpu-1"), "gpu-1");
  EXPECT_EQ(FirstHostOfNodeList("a,b"), "a");
  EXPECT_EQ(FirstHostOfNodeList("node[03-05,9],login1"), "node03");
  EXPECT_EQ(FirstHostOfNodeList("node[7,9-10]"), "node7");
  EXPECT_EQ(FirstHostOfNodeList("rack[1-2]-n[4-5]"), "rack1-n[4-5]");  // only the first range
  EXPECT_THROW(FirstHostOfNodeList("node[1-3"), std::invalid_argument);
}

// The launchers' variables: torchrun's first, then an srun step's; a batch script's shell
// (SLURM_NTASKS without step variables) stays one process.
TEST(Distributed, RanksFromTheLaunchersVariables) {
  const char* names[] = {
      "RANK",         "WORLD_SIZE",           "MASTER_ADDR",         "MASTER_PORT",
      "SLURM_PROCID", "SLURM_STEP_NUM_TASKS", "SLURM_STEP_NODELIST", "SLURM_JOB_NODELIST",
      "SLURM_JOB_ID", "SLURM_STEP_ID",        "SLURM_NTASKS",        "GLOO_SOCKET_IFNAME"};
  auto clear = [&] {
    for (const char* n : names) unsetenv(n);
  };
  clear();
  croco::DistributedOptions o = croco::DistributedOptionsFromEnvironment();
  EXPECT_FALSE(o.enabled());
  setenv("SLURM_NTASKS", "4", 1);
  setenv("SLURM_PROCID", "0", 1);
  EXPECT_FALSE(croco::DistributedOptionsFromEnvironment().enabled()) << "a batch script's shell";
  setenv("SLURM_STEP_NUM_TASKS", "4", 1);
  setenv("SLURM_PROCID", "3", 1);
  setenv("SLURM_STEP_NODELIST", "cn[12-13]", 1);
  setenv("SLURM_JOB_ID", "1234", 1);
  setenv("SLURM_STEP_ID", "2", 1);
  setenv("GLOO_SOCKET_IFNAME", "ib0", 1);
  o = croco::DistributedOptionsFromEnvironment();
  EXPECT_EQ(o.rank, 3);
  EXPECT_EQ(o.world_size, 4);
  EXPECT_EQ(o.master_addr, "cn12");
  EXPECT_EQ(o.master_port, 20000 + (1234 * 37 + 2) % 30000);
  EXPECT_EQ(o.interface, "ib0");
  EXPECT_EQ(o.Check(), "");
  setenv("MASTER_PORT", "29999", 1);
  EXPECT_EQ(croco::DistributedOptionsFromEnvironment().master_port, 29999);
  // torchrun's variables win over Slurm's.
  setenv("RANK", "1", 1);
  setenv("WORLD_SIZE", "2", 1);
  setenv("MASTER_ADDR", "10.0.0.5", 1);
  o = croco::DistributedOptionsFromEnvironment();
  EXPECT_EQ(o.rank, 1);
  EXPECT_EQ(o.world_size, 2);
  EXPECT_EQ(o.master_addr, "10.0.0.5");
  EXPECT_EQ(o.source, "RANK/WORLD_SIZE");
  setenv("RANK", "one", 1);
  EXPECT_THROW(croco::DistributedOptionsFromEnvironment(), std::invalid_argument);
  setenv("RANK", "1", 1);
  setenv("MASTER_PORT", "70000", 1);
  EXPECT_THROW(croco::DistributedOptionsFromEnvironment(), std::invalid_argument);
  clear();
}

}  // namespace
}  // namespace xvc
