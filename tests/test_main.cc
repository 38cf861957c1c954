// The gtest main of every xvc test: quiet logging and a fresh, fixed seed before each test, so a
// test's randomness never depends on which tests ran before it.
#include <gtest/gtest.h>
#include <spdlog/spdlog.h>

#include <cstdlib>

#include "tests/test_util.h"

namespace {

class ReseedListener : public testing::EmptyTestEventListener {
  void OnTestStart(const testing::TestInfo&) override {
    std::srand(42);
    xvc::test::Rng().seed(42);
  }
};

}  // namespace

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  spdlog::set_level(spdlog::level::warn);
  testing::UnitTest::GetInstance()->listeners().Append(new ReseedListener);
  return RUN_ALL_TESTS();
}
