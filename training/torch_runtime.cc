#include "training/torch_runtime.h"

#include <dlfcn.h>
#include <torch/torch.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <thread>

namespace xvc {

std::string TorchThreadOptions::Check() const {
  if (intra_op_threads < 0)
    return "intra_op_threads must be >= 0, got " + std::to_string(intra_op_threads);
  if (blas_threads < 0) return "blas_threads must be >= 0, got " + std::to_string(blas_threads);
  return "";
}

void ConfigureTorchThreads(const TorchThreadOptions& options) {
  const int cores = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  torch::set_num_threads(options.intra_op_threads > 0 ? options.intra_op_threads : cores);
  // openblas_set_num_threads exists only when OpenBLAS is the loaded BLAS: look it up instead of
  // linking it.
  using SetThreads = void (*)(int);
  if (auto set = reinterpret_cast<SetThreads>(dlsym(RTLD_DEFAULT, "openblas_set_num_threads")))
    set(options.blas_threads > 0 ? options.blas_threads : cores);
}

std::string LoadedBlasLibrary() {
  std::ifstream maps("/proc/self/maps");
  std::string line;
  while (std::getline(maps, line)) {
    const size_t slash = line.find('/');
    if (slash == std::string::npos) continue;
    const std::string path = line.substr(slash);
    const std::string name = std::filesystem::path(path).filename().string();
    if (name.rfind("libblas", 0) == 0 || name.rfind("libopenblas", 0) == 0 ||
        name.rfind("libtatlas", 0) == 0 || name.rfind("libsatlas", 0) == 0) {
      std::error_code error;
      const auto real = std::filesystem::canonical(path, error);
      return error ? path : real.string();
    }
  }
  return "";
}

std::string BlasKind() {
  const std::string path = LoadedBlasLibrary();
  if (path.find("openblas") != std::string::npos) return "openblas";
  if (path.find("atlas") != std::string::npos) return "atlas";
  if (path.find("blas") != std::string::npos) return "reference";
  return "unknown";
}

double MeasureMatmulGflops(int n, int repeats) {
  torch::NoGradGuard no_grad;
  const torch::Tensor a = torch::randn({n, n});
  const torch::Tensor b = torch::randn({n, n});
  torch::Tensor c = torch::mm(a, b);  // warm-up (and loads the BLAS)
  double best = 1e30;
  for (int r = 0; r < repeats; ++r) {
    const auto start = std::chrono::steady_clock::now();
    c = torch::mm(a, b);
    best = std::min(
        best, std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  }
  return 2.0 * n * n * static_cast<double>(n) / best / 1e9;
}

}  // namespace xvc
