#pragma once
// Timing helpers for the benchmarks (run by hand; figures go to docs/benchmarks.md).

#include <sys/resource.h>

#include <chrono>
#include <functional>

namespace xvc::bench {

inline double Seconds(const std::function<void()>& f) {
  const auto start = std::chrono::steady_clock::now();
  f();
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

// Peak resident memory of the process so far, MiB.
inline double PeakRssMiB() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  return usage.ru_maxrss / 1024.0;
}

}  // namespace xvc::bench
