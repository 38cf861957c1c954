#pragma once
// LibTorch process set-up: thread counts and which BLAS the process really loaded.
//
// Debian's libtorch calls the system BLAS through the libblas.so.3 alternative (OpenBLAS or ATLAS,
// whichever is selected). On a 2-core machine the choice and the split between OpenMP (ATen's
// intra-op pool) and OpenBLAS's own threads changes a training step by several times
// (docs/benchmarks.md), and LibTorch defaults to one thread there. Every xvc binary that runs
// LibTorch calls ConfigureTorchThreads first.

#include <cstddef>
#include <cstdint>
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

// How idle threads of the two pools wait. LibTorch's elementwise operators run on libgomp's pool,
// its matrix products on OpenBLAS's own; on 2 cores a pool that spins after its work takes a
// core from the other. Measured with bench_train (docs/benchmarks.md): a vitb_small step at batch
// 16 took 32.9 s with libgomp waiting actively, 23.1 s with the defaults, 19.3 s with OpenBLAS's
// threads sleeping right after their work (OPENBLAS_THREAD_TIMEOUT=1) and 18.8 s with libgomp's
// spinning shortened too (GOMP_SPINCOUNT=10000); a tiny-preset step went from 0.22 to 0.12 s with
// the second. Both libraries read these settings from the environment
// when they load, before main, so this sets the missing ones (never overriding the user's) and
// re-executes the program (same pid, same arguments). Call it first thing in main. A set
// XVC_THREAD_ENVIRONMENT (the re-executed process has it) turns it off. Returns when nothing
// needed changing or exec failed (the program then runs with the defaults: slower, not wrong).
//
// The same re-execution points this process (not the system) at Debian's pthread OpenBLAS: its
// folder goes first on LD_LIBRARY_PATH, so LibTorch's libblas.so.3 resolves there whatever the
// system-wide libblas.so.3 alternative selects (ATLAS ran a training step 2.4x slower,
// docs/benchmarks.md). XVC_BLAS=system keeps the system's choice.
void EnsureThreadWaitEnvironment(char** argv);

// The folder of Debian's pthread OpenBLAS (libblas.so.3, liblapack.so.3), "" when not installed.
std::string OpenBlasLibraryDirectory();

// A caching allocator for LibTorch's CPU tensors. Large blocks (>= min_cached_bytes) come from
// 2 MiB-aligned anonymous mappings with transparent huge pages requested, and go back to a free
// list of their size class instead of to the kernel, so that the tensors a training step allocates
// again at every step (activations, gradients, attention weights) reuse memory that is already
// mapped. Why: glibc returns such blocks to the kernel with munmap, and each first touch of a
// 4 KiB page then costs a page fault; on the 2-core dev VM that is about 9 us per page, 80 ms for
// one 38 MB activation, and several seconds per vitb_small step (docs/benchmarks.md). Small blocks
// go to malloc as before. Thread-safe; blocks outlive the allocator's uninstall (they carry their
// own deleter).
struct CachingAllocatorOptions {
  size_t min_cached_bytes = size_t{1} << 20;
  // Bytes kept in the free lists at most; a miss that would go over releases all of them first.
  // 0 = half the machine's physical memory.
  size_t max_cached_bytes = 0;

  std::string Check() const;
};

struct CachingAllocatorStats {
  int64_t hits = 0, misses = 0;  // large-block requests served from the cache / mapped anew
  int64_t releases = 0;          // times the cache was emptied to stay under its bound
  size_t bytes_in_use = 0;       // large blocks handed out (size-class bytes)
  size_t bytes_cached = 0;       // large blocks in the free lists
};

// Makes the caching allocator LibTorch's CPU allocator (enable = true) or puts the default one
// back (false). The first call fixes the options; later calls only switch.
void UseCachingCpuAllocator(bool enable, const CachingAllocatorOptions& options = {});
CachingAllocatorStats CachingCpuAllocatorStats();
// Returns the cached free blocks to the kernel.
void ReleaseCachedCpuMemory();

// glibc malloc for the data loader's image buffers (OpenCV's decoded and jittered images, 0.2-0.6
// MB each, allocated and freed for every sample): a fixed mmap threshold of 4 MiB and a trim
// threshold of 256 MiB, so that freed buffers stay in their thread's arena instead of going back
// to the kernel and faulting in again. On the dev VM the loader went from 634 to 1,931-2,092
// images/s (docs/benchmarks.md). Process-wide and permanent (it turns off glibc's adaptive
// threshold), applied once; the trainer's data loader calls it. Returns whether glibc accepted.
bool TuneMallocForImageBuffers();

// The real file behind the BLAS the process loaded (symlinks resolved), e.g.
// "/usr/lib/x86_64-linux-gnu/openblas-pthread/libblas.so.3", or "" when none is mapped yet.
std::string LoadedBlasLibrary();

// "openblas", "atlas", "reference" or "unknown", from LoadedBlasLibrary().
std::string BlasKind();

// Measured rate of a square fp32 matrix product of size n (GFLOP/s, best of `repeats`).
double MeasureMatmulGflops(int n, int repeats);
// The machine's fastest fp32 product rate: the best of torch::mm (the loaded BLAS) and of the
// oneDNN sgemm xvc's kernels call (kernels::Gemm), on 2048^2 and 3072^2 products. The reference
// of the benchmarks' "share of the peak" (torch::mm alone is OpenBLAS's rate, which oneDNN beats on
// AVX-512 machines: a share above 100 % otherwise).
double MeasurePeakGemmGflops(int repeats);

}  // namespace xvc
