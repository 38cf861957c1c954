#include <gtest/gtest.h>

#include <string>

#include "stages/catalogue/catalogue.h"
#include "stages/report/report.h"
#include "tests/stages/catalogue/records.h"
#include "tests/test_util.h"

namespace xvc {
namespace {

using test::Image;

// Names end up in the report page: quotes of either kind, angle brackets and ampersands are
// escaped, so a folder named to inject an attribute or a script stays text.
TEST(Report, EscapesEveryNameInThePage) {
  test::TempDir dir;
  Catalogue catalogue(dir.File("c.sqlite"));
  const int64_t dataset = catalogue.UpsertDataset("x' onload='alert(4)", "arkitscenes", "/data");
  const int64_t scene = catalogue.UpsertScene(dataset, "<script>alert(5)</script>", "s", "m.ply");
  catalogue.ReplaceImages(scene, {Image("a\" onerror=\"alert(6).png")});
  ReportOptions options;
  options.html_path = dir.File("report.html");
  const std::string html = RenderReportHtml(BuildReport(&catalogue, options));
  EXPECT_EQ(html.find("' onload='"), std::string::npos);
  EXPECT_EQ(html.find("<script>alert"), std::string::npos);
  EXPECT_EQ(html.find("\" onerror=\""), std::string::npos);
  EXPECT_NE(html.find("x&#39; onload=&#39;alert(4)"), std::string::npos);
}

}  // namespace
}  // namespace xvc
