#include "stages/workflow/workflow.h"

#include <gtest/gtest.h>

#include <string>
#include <vector>

namespace xvc {
namespace {

// The words a workflow step's option becomes: a value starting with '-' is bound to its option
// with '=' (so "--force" from ${ENV} stays a value); step names are a safe set; a stage killed
// by a signal is named by it.
TEST(WorkflowWords, DashedValuesAreBoundSafeNamesAndSignalsNamed) {
  EXPECT_EQ(OptionWords("units", {"a/1", "a/2"}).words,
            (std::vector<std::string>{"--units", "a/1", "a/2"}));
  EXPECT_EQ(OptionWords("units", {"a/1", "--force"}).words,
            (std::vector<std::string>{"--units=a/1", "--units=--force"}));
  EXPECT_EQ(OptionWords("min-score", {"-0.5"}).words,
            (std::vector<std::string>{"--min-score=-0.5"}));
  EXPECT_EQ(OptionWords("force", {}).words, (std::vector<std::string>{"--force"}));
  for (const char* good : {"ingest", "crops-2", "extract_v1.2", "A9"})
    EXPECT_TRUE(IsSafeStepName(good)) << good;
  for (const char* bad :
       {"", "-x", ".hidden", "a b", "ingest$(touch${IFS}PWNED)", "a\"b", "a/b", "a'b", "a;b"})
    EXPECT_FALSE(IsSafeStepName(bad)) << bad;
  EXPECT_FALSE(IsSafeStepName(std::string(65, 'a')));
  EXPECT_EQ(DescribeExitCode(139), "killed by SIGSEGV (Segmentation fault)");
  EXPECT_EQ(DescribeExitCode(137), "killed by SIGKILL (Killed)");
  EXPECT_EQ(DescribeExitCode(2), "exit code 2");
}

}  // namespace
}  // namespace xvc
