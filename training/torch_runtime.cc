#include "training/torch_runtime.h"

#include <c10/core/CPUAllocator.h>
#include <dlfcn.h>
#include <malloc.h>
#include <sys/mman.h>
#include <torch/torch.h>
#include <unistd.h>

#include <bit>
#include <cerrno>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <thread>
#include <unordered_map>
#include <utility>
#include <vector>

#include "training/cpu_kernels.h"

namespace xvc {

namespace {
// Chosen by bench_train on a vitb_small step (training/torch_runtime.h).
constexpr std::pair<const char*, const char*> kThreadWaitSettings[] = {
    {"OPENBLAS_THREAD_TIMEOUT", "1"},  // OpenBLAS workers sleep right after their work
    {"GOMP_SPINCOUNT", "10000"},       // libgomp workers spin ~10k turns, not 300k, then sleep
};
}  // namespace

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

std::string OpenBlasLibraryDirectory() {
#ifdef XVC_OPENBLAS_DIR
  const char* dir = XVC_OPENBLAS_DIR;
#else
  const char* dir = "";
#endif
  std::error_code error;
  if (*dir == '\0' || !std::filesystem::exists(std::filesystem::path(dir) / "libblas.so.3", error))
    return "";
  return dir;
}

void EnsureThreadWaitEnvironment(char** argv) {
  if (std::getenv("XVC_THREAD_ENVIRONMENT") != nullptr) return;
  bool changed = false;
  for (const auto& [name, value] : kThreadWaitSettings) {
    if (std::getenv(name) == nullptr) {
      setenv(name, value, /*overwrite=*/0);
      changed = true;
    }
  }
  // OpenBLAS for this process only: its folder first on the loader's path, so that LibTorch's
  // libblas.so.3 resolves there whatever the system-wide alternative points at.
  const char* blas = std::getenv("XVC_BLAS");
  const std::string openblas = OpenBlasLibraryDirectory();
  if ((blas == nullptr || std::string(blas) != "system") && !openblas.empty()) {
    const char* current = std::getenv("LD_LIBRARY_PATH");
    const std::string path = current ? current : "";
    if (path != openblas && path.rfind(openblas + ":", 0) != 0) {
      setenv("LD_LIBRARY_PATH", (path.empty() ? openblas : openblas + ":" + path).c_str(), 1);
      changed = true;
    }
  }
  setenv("XVC_THREAD_ENVIRONMENT", "1", 1);
  if (changed) execv("/proc/self/exe", argv);
}

// ---- caching CPU allocator ----

namespace {

constexpr size_t kHugePage = size_t{2} << 20;
constexpr size_t kHeaderBytes = 64;  // c10's CPU alignment; the header sits just before the data
constexpr uint64_t kLargeMagic = 0x786376636163684cULL, kSmallMagic = 0x7863766361636853ULL;

struct BlockHeader {
  uint64_t magic;
  size_t class_bytes;  // mapping length for large blocks
};

BlockHeader* HeaderOf(void* data) {
  return reinterpret_cast<BlockHeader*>(static_cast<char*>(data) - kHeaderBytes);
}

// Mapping length for a request of n bytes: header included, whole huge pages up to 64 MiB, then
// sixteenths of the power of two below (at most 1/16 waste).
size_t SizeClass(size_t n) {
  const size_t total = n + kHeaderBytes;
  const size_t granule = total > (size_t{64} << 20) ? std::bit_floor(total) / 16 : kHugePage;
  return (total + granule - 1) / granule * granule;
}

// A 2 MiB-aligned anonymous mapping of `bytes` (a multiple of 2 MiB) with huge pages requested,
// or nullptr.
void* MapAligned(size_t bytes) {
  void* raw = mmap(nullptr, bytes + kHugePage, PROT_READ | PROT_WRITE,
                   MAP_PRIVATE | MAP_ANONYMOUS | MAP_NORESERVE, -1, 0);
  if (raw == MAP_FAILED) return nullptr;
  const uintptr_t start = reinterpret_cast<uintptr_t>(raw);
  const uintptr_t aligned = (start + kHugePage - 1) / kHugePage * kHugePage;
  if (aligned > start) munmap(raw, aligned - start);
  if (const size_t tail = start + kHugePage - aligned; tail > 0)
    munmap(reinterpret_cast<void*>(aligned + bytes), tail);
  madvise(reinterpret_cast<void*>(aligned), bytes, MADV_HUGEPAGE);  // advice only
  return reinterpret_cast<void*>(aligned);
}

class CachingCpuAllocator final : public c10::Allocator {
 public:
  explicit CachingCpuAllocator(const CachingAllocatorOptions& options) : options_(options) {
    if (options_.max_cached_bytes == 0) {
      options_.max_cached_bytes = static_cast<size_t>(sysconf(_SC_PHYS_PAGES)) *
                                  static_cast<size_t>(sysconf(_SC_PAGESIZE)) / 2;
    }
  }

  c10::DataPtr allocate(size_t n) const override {
    void* data = n == 0 ? nullptr : Allocate(n);
    return {data, data, &Free, c10::Device(c10::DeviceType::CPU)};
  }
  c10::DeleterFnPtr raw_deleter() const override { return &Free; }

  CachingAllocatorStats Stats() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return stats_;
  }

  void ReleaseCached() const {
    std::lock_guard<std::mutex> lock(mutex_);
    ReleaseLocked();
  }

  static void Free(void* data);

 private:
  void* Allocate(size_t n) const {
    if (n < options_.min_cached_bytes) {
      void* base = nullptr;
      if (posix_memalign(&base, kHeaderBytes, n + kHeaderBytes) != 0 || base == nullptr)
        TORCH_CHECK(false, "xvc caching allocator: out of memory allocating ", n, " bytes");
      *static_cast<BlockHeader*>(base) = {kSmallMagic, 0};
      return static_cast<char*>(base) + kHeaderBytes;
    }
    const size_t bytes = SizeClass(n);
    void* base = nullptr;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (auto it = free_.find(bytes); it != free_.end() && !it->second.empty()) {
        base = it->second.back();
        it->second.pop_back();
        stats_.bytes_cached -= bytes;
        ++stats_.hits;
      } else {
        ++stats_.misses;
        if (stats_.bytes_cached + bytes > options_.max_cached_bytes) ReleaseLocked();
      }
      stats_.bytes_in_use += bytes;
    }
    if (base == nullptr) {
      base = MapAligned(bytes);
      if (base == nullptr) {  // out of address space or memory: give the cache back, try again
        ReleaseCached();
        base = MapAligned(bytes);
      }
      if (base == nullptr) {
        const std::string why = std::strerror(errno);
        std::lock_guard<std::mutex> lock(mutex_);
        stats_.bytes_in_use -= bytes;
        TORCH_CHECK(false, "xvc caching allocator: cannot map ", bytes, " bytes (", why, ")");
      }
      *static_cast<BlockHeader*>(base) = {kLargeMagic, bytes};
    }
    return static_cast<char*>(base) + kHeaderBytes;
  }

  void Recycle(void* base, size_t bytes) const {
    std::lock_guard<std::mutex> lock(mutex_);
    stats_.bytes_in_use -= bytes;
    if (stats_.bytes_cached + bytes > options_.max_cached_bytes) {
      munmap(base, bytes);
      return;
    }
    free_[bytes].push_back(base);
    stats_.bytes_cached += bytes;
  }

  void ReleaseLocked() const {
    for (auto& [bytes, bases] : free_) {
      for (void* base : bases) munmap(base, bytes);
      bases.clear();
    }
    stats_.bytes_cached = 0;
    ++stats_.releases;
  }

  CachingAllocatorOptions options_;
  mutable std::mutex mutex_;
  mutable std::unordered_map<size_t, std::vector<void*>> free_;  // size class -> mapping bases
  mutable CachingAllocatorStats stats_;
};

// Never destroyed: tensors may be freed during static destruction.
CachingCpuAllocator* g_caching_allocator = nullptr;
std::once_flag g_caching_allocator_once;

void CachingCpuAllocator::Free(void* data) {
  if (data == nullptr) return;
  BlockHeader* header = HeaderOf(data);
  if (header->magic == kSmallMagic) {
    std::free(header);
  } else {
    TORCH_CHECK(header->magic == kLargeMagic, "xvc caching allocator: freeing a foreign block");
    g_caching_allocator->Recycle(header, header->class_bytes);
  }
}

}  // namespace

std::string CachingAllocatorOptions::Check() const {
  if (min_cached_bytes < kHeaderBytes)
    return "min_cached_bytes must be >= " + std::to_string(kHeaderBytes);
  return "";
}

void UseCachingCpuAllocator(bool enable, const CachingAllocatorOptions& options) {
  if (const std::string problem = options.Check(); !problem.empty())
    throw std::invalid_argument("caching allocator: " + problem);
  std::call_once(g_caching_allocator_once,
                 [&] { g_caching_allocator = new CachingCpuAllocator(options); });
  c10::SetCPUAllocator(
      enable ? static_cast<c10::Allocator*>(g_caching_allocator) : c10::GetDefaultCPUAllocator(),
      /*priority=*/1);
}

CachingAllocatorStats CachingCpuAllocatorStats() {
  return g_caching_allocator ? g_caching_allocator->Stats() : CachingAllocatorStats{};
}

void ReleaseCachedCpuMemory() {
  if (g_caching_allocator) g_caching_allocator->ReleaseCached();
}

bool TuneMallocForImageBuffers() {
  static const bool tuned =
      mallopt(M_MMAP_THRESHOLD, 4 << 20) == 1 && mallopt(M_TRIM_THRESHOLD, 256 << 20) == 1;
  return tuned;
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
    torch::mm_out(c, a, b);  // into the same output: a fresh one would time its page faults too
    best = std::min(
        best, std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  }
  return 2.0 * n * n * static_cast<double>(n) / best / 1e9;
}

double MeasurePeakGemmGflops(int repeats) {
  double best = 0;
  for (int n : {2048, 3072}) {
    best = std::max(best, MeasureMatmulGflops(n, repeats));
    if (!croco::kernels::HaveDnnlSgemm() && !croco::kernels::HaveSgemm()) continue;
    const torch::Tensor a = torch::randn({n, n}), b = torch::randn({n, n});
    torch::Tensor c = torch::empty({n, n});
    double fastest = 1e30;
    for (int r = 0; r <= repeats; ++r) {  // the first call warms up
      const auto start = std::chrono::steady_clock::now();
      croco::kernels::Gemm(false, false, n, n, n, 1.0f, a.data_ptr<float>(), n, b.data_ptr<float>(),
                           n, 0.0f, c.data_ptr<float>(), n);
      if (r > 0)
        fastest = std::min(
            fastest,
            std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
    }
    best = std::max(best, 2.0 * n * n * static_cast<double>(n) / fastest / 1e9);
  }
  return best;
}

}  // namespace xvc
