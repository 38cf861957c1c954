#pragma once
// Messages shared by the crop stages: skipped items counted by reason (logged one by one, summed
// in the unit's message). Option problems are joined by JoinedProblems (geometry/error.h).

#include <spdlog/spdlog.h>

#include <map>
#include <mutex>
#include <sstream>
#include <string>

namespace xvc {

// A pair skipped inside a unit: the countable reason, and the detail for the log.
struct PairSkip {
  std::string reason, detail;
};

class SkipCounter {
 public:
  void Add(const std::string& unit, const PairSkip& skip) {
    Log(unit, skip, "pair");
    Count(skip.reason);
  }
  // The two halves of Add, for skips logged per one thing (an image) and counted per another (the
  // crops it takes with it).
  static void Log(const std::string& unit, const PairSkip& skip, const char* item) {
    SPDLOG_WARN("{}: {} skipped: {} ({})", unit, item, skip.reason, skip.detail);
  }
  void Count(const std::string& reason, int n = 1) {
    std::lock_guard<std::mutex> lock(mutex_);
    counts_[reason] += n;
  }
  std::map<std::string, int> counts() const { return counts_; }

 private:
  std::mutex mutex_;
  std::map<std::string, int> counts_;
};

inline std::string CountsText(const std::map<std::string, int>& counts) {
  std::string text;
  for (const auto& [reason, count] : counts)
    text += (text.empty() ? "" : ", ") + reason + " x" + std::to_string(count);
  return text;
}

}  // namespace xvc
