// The report as people look at it: rendered by Debian's chromium (headless) at 1400 and 420 CSS
// pixels, where it must show every section, give every plot both axes, fit the viewport (wide
// tables scroll inside their own box) and raise no script error. Screenshots go to
// <build>/test-artifacts/ for a developer to look at.
#include <gtest/gtest.h>

#include <filesystem>
#include <nlohmann/json.hpp>
#include <regex>

#include "geometry/file_util.h"
#include "stages/catalogue/sqlite.h"
#include "tests/stages/pipeline_util.h"
#include "tests/test_util.h"

namespace xvc {
namespace {
namespace fs = std::filesystem;

// Runs in the report's frame: collects errors, then measures the page once it has loaded and
// posts the figures to the harness page around it.
const char* kCheckScript = R"js(<script>
window.__errors = [];
window.addEventListener('error', function (e) { window.__errors.push(String(e.message)); });
window.addEventListener('load', function () {
  var all = function (q) { return Array.prototype.slice.call(document.querySelectorAll(q)); };
  var plots = all('svg.plot');
  var result = {
    width: window.innerWidth,
    scrollWidth: document.documentElement.scrollWidth,
    plots: plots.length,
    plotsWithoutAxes: plots.filter(function (p) {
      return !(p.querySelector('.axis.x') && p.querySelector('.axis.y'));
    }).length,
    tooWide: all('body *').filter(function (e) {
      return e.getBoundingClientRect().right > window.innerWidth + 1 && !e.closest('.scroll');
    }).slice(0, 5).map(function (e) { return e.tagName + '.' + e.className; }),
    sections: all('h2, h3').map(function (h) { return h.textContent; }),
    // The completion figure's column names, each over its quarter of the image (2 px slack).
    completions: all('figure.completion').length,
    completionMisaligned: all('figure.completion').filter(function (f) {
      var img = f.querySelector('img').getBoundingClientRect();
      var cols = Array.prototype.slice.call(f.querySelectorAll('.cols > div'));
      return cols.length != 4 || cols.some(function (c, i) {
        var r = c.getBoundingClientRect();
        return Math.abs(r.left - (img.left + i * img.width / 4)) > 2 ||
               Math.abs(r.width - img.width / 4) > 2;
      });
    }).length,
    // Tables wider than their box, and those of them without the edge shadows that say so.
    cutTables: all('.scroll').filter(function (e) { return e.scrollWidth > e.clientWidth + 1; }).length,
    cutTablesWithoutHint: all('.scroll').filter(function (e) {
      return e.scrollWidth > e.clientWidth + 1 &&
             getComputedStyle(e).backgroundAttachment.indexOf('local') < 0;
    }).length,
    errors: window.__errors
  };
  window.parent.postMessage(JSON.stringify(result), '*');
});
</script>)js";

std::string Unescape(std::string text) {
  for (const auto& [from, to] : std::vector<std::pair<std::string, std::string>>{
           {"&quot;", "\""}, {"&lt;", "<"}, {"&gt;", ">"}, {"&amp;", "&"}}) {
    for (size_t at = text.find(from); at != std::string::npos; at = text.find(from, at + 1))
      text.replace(at, from.size(), to);
  }
  return text;
}

// Loads `report` in a frame `width` pixels wide (headless chromium's window is at least 500 wide,
// so the frame sets the width) and returns what the check script measured.
nlohmann::json LookAt(const test::TempDir& dir, const std::string& report, int width,
                      const std::string& screenshot) {
  std::string html = ReadFileToString(report);
  const size_t head = html.find("<head>");
  EXPECT_NE(head, std::string::npos);
  html.insert(head + 6, kCheckScript);
  const std::string page = dir.File("checked-" + std::to_string(width) + ".html");
  test::WriteText(page, html);
  const std::string harness = dir.File("harness-" + std::to_string(width) + ".html");
  test::WriteText(
      harness, "<!DOCTYPE html><html><body style='margin:0'><iframe src='" +
                   fs::path(page).filename().string() + "' style='width:" + std::to_string(width) +
                   "px;height:2400px;border:0'></iframe><pre id='result'></pre><script>"
                   "window.addEventListener('message',function(e){document.getElementById("
                   "'result').textContent=e.data;});</script></body></html>");
  const std::string chromium =
      "chromium --headless --no-sandbox --disable-gpu --hide-scrollbars "
      "--virtual-time-budget=5000 --window-size=" +
      std::to_string(std::max(width, 500)) + ",2400 ";
  const test::CommandResult dom =
      test::RunCommand(chromium + "--dump-dom 'file://" + harness + "' 2>/dev/null");
  EXPECT_EQ(dom.exit_code, 0) << dom.output;
  test::RunCommand(chromium + "--screenshot='" + screenshot + "' 'file://" + harness +
                   "' > /dev/null 2>&1");
  const std::string open = "<pre id=\"result\">";
  const size_t start = dom.output.find(open);
  const size_t end = dom.output.find("</pre>", start);
  if (start == std::string::npos || end == std::string::npos) {
    ADD_FAILURE() << "the check script reported nothing (did the page load?): "
                  << dom.output.substr(0, 2000);
    return nlohmann::json::object();
  }
  return nlohmann::json::parse(
      Unescape(dom.output.substr(start + open.size(), end - start - open.size())));
}

// A damaged catalogue's angles (inf, 1e300) do not stop the report: the pairs are counted, left
// out of the plots, and the page says how many.
TEST(Report, NonFiniteAndAbsurdPairValuesAreCountedNotPlotted) {
  test::TempDir dir;
  test::RenderSmallScenes(dir.File("raw"), {"7101"}, 16);
  test::WriteText(dir.File("manifest.yaml"),
                  "name: rooms\nkind: arkitscenes\nroot: raw\nscenes: [\"7101\"]\n");
  const std::string catalogue = dir.File("c.sqlite");
  test::RunStagesOn(catalogue, {{"ingest", {"--manifest", dir.File("manifest.yaml")}},
                                {"visibility", {}},
                                {"overlap", {}},
                                {"select", {}},
                                {"crops", {}}});
  if (HasFatalFailure()) return;
  {
    Database db(catalogue, false);
    db.Execute(
        "UPDATE pairs SET angle_deg = 1e999 WHERE pair_id = (SELECT MIN(pair_id) FROM pairs WHERE "
        "selected = 1); UPDATE pairs SET angle_deg = 1e300 WHERE pair_id = (SELECT MAX(pair_id) "
        "FROM pairs); UPDATE pairs SET score = -1e999 WHERE pair_id = (SELECT MAX(pair_id) - 1 "
        "FROM pairs)");
  }
  const test::CommandResult r =
      test::RunStage("report", {"--catalogue", catalogue, "--out", dir.File("report.html")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string html = ReadFileToString(dir.File("report.html"));
  EXPECT_NE(html.find("2 candidate pairs have an IoU, angle or score that is not a finite number"),
            std::string::npos);
  const nlohmann::json figures = nlohmann::json::parse(ReadFileToString(dir.File("report.json")));
  EXPECT_EQ(figures["datasets"][0]["pairs_not_finite"], 2);
  EXPECT_LE(figures["datasets"][0]["histograms"]["angle_deg"]["hi"].get<double>(), 180);
}

TEST(ReportInABrowser, EverySectionAxesOnEveryPlotAndNoOverflowAt1400And420Pixels) {
  ASSERT_EQ(test::RunCommand("command -v chromium").exit_code, 0)
      << "Debian's chromium is needed for this test (./scripts/setup installs it)";
  test::TempDir dir;
  test::RenderSmallScenes(dir.File("raw"), {"7001", "7002"}, 24);
  test::WriteText(dir.File("manifest.yaml"),
                  "name: rooms <&> \"quoted\"\nkind: arkitscenes\nroot: raw\nscenes: [\"7001\", "
                  "\"7002\"]\n");
  const std::string catalogue = dir.File("c.sqlite");
  test::RunStagesOn(catalogue, {{"ingest", {"--manifest", dir.File("manifest.yaml")}},
                                {"visibility", {}},
                                {"overlap", {}},
                                {"select", {}},
                                {"crops", {}},
                                {"extract", {"--out", dir.File("crops"), "--no-progress"}}});
  if (HasFatalFailure()) return;
  test::CommandResult r =
      test::RunStage("train", {"--catalogue", catalogue, "--run-dir", dir.File("train"), "--preset",
                               "tiny", "--steps", "6", "--batch-size", "4", "--log-every", "1",
                               "--checkpoint-every", "6"});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  r = test::RunStage("report", {"--catalogue", catalogue, "--out", dir.File("report.html"),
                                "--train-run", dir.File("train")});
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string html = ReadFileToString(dir.File("report.html"));
  EXPECT_NE(html.find("Training loss"), std::string::npos);
  EXPECT_NE(html.find("data:image/png;base64,iVBOR"), std::string::npos) << "completion figure";
  EXPECT_NE(html.find("class='frames'><img"), std::string::npos) << "frames with crop boxes";
  EXPECT_NE(html.find(" crop pairs: "), std::string::npos) << "the crop stage's throughput";
  EXPECT_NE(html.find("/s per thread"), std::string::npos);
  // Provenance: the manifest as written, with its absolute path, escaped.
  const nlohmann::json figures = nlohmann::json::parse(ReadFileToString(dir.File("report.json")));
  EXPECT_EQ(figures["datasets"][0]["manifest"]["path"],
            fs::absolute(dir.File("manifest.yaml")).lexically_normal().string());
  EXPECT_EQ(figures["datasets"][0]["manifest"]["text"],
            ReadFileToString(dir.File("manifest.yaml")));
  EXPECT_NE(html.find("name: rooms &lt;&amp;&gt; &quot;quoted&quot;\nkind: arkitscenes"),
            std::string::npos)
      << "the manifest's text in the provenance section";
  // A folder that is no training run is named as such.
  r = test::RunStage("report", {"--catalogue", catalogue, "--out", dir.File("x.html"),
                                "--train-run", dir.File("crops")});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find(dir.File("crops/losses.csv") + ": no losses.csv"), std::string::npos)
      << r.output;
  // Every drop of the funnel has its reason, the score threshold's too; the crops' folder is named.
  const std::string page = ReadFileToString(dir.File("report.html"));
  EXPECT_NE(page.find(" extracted to <code>" + dir.File("crops") + "</code>"), std::string::npos);
  EXPECT_NE(page.find("too little overlap, or a viewpoint change too small or too large (the score "
                      "peaks at α = 60°)"),
            std::string::npos);
  EXPECT_NE(page.find("so a scene keeps about one pair per group of overlapping images"),
            std::string::npos);
  // Rendered ARKitScenes rooms: the Scenes table has their frame columns beside the crop count.
  EXPECT_NE(page.find("<th>crop pairs</th><th>frames listed</th><th>without pose</th>"),
            std::string::npos);
  // Whole-number histograms are labelled by value; the best gallery crop is in the top 1/n.
  EXPECT_TRUE(std::regex_search(page, std::regex("<title>pairs \\d+: \\d+</title>")));
  EXPECT_EQ(page.find("<title>pairs ["), std::string::npos);
  EXPECT_NE(page.find(" %): IoU"), std::string::npos);
  EXPECT_EQ(page.find("(top 0 %)"), std::string::npos);
  const fs::path artifacts = fs::path(test::BinDir()).parent_path() / "test-artifacts";
  fs::create_directories(artifacts);
  for (const int width : {1400, 420}) {
    const std::string shot = (artifacts / ("report-" + std::to_string(width) + ".png")).string();
    const nlohmann::json seen = LookAt(dir, dir.File("report.html"), width, shot);
    std::printf("[figures] report at %d px: %s; screenshot %s\n", width, seen.dump().c_str(),
                shot.c_str());
    ASSERT_TRUE(seen.contains("width")) << seen.dump();
    EXPECT_EQ(seen["width"], width);
    EXPECT_LE(seen["scrollWidth"].get<int>(), width)
        << "content wider than the viewport: " << seen["tooWide"].dump();
    EXPECT_TRUE(seen["errors"].empty()) << seen["errors"].dump();
    EXPECT_GE(seen["plots"].get<int>(), 7);
    EXPECT_EQ(seen["plotsWithoutAxes"], 0);
    // At 420 px the wide tables scroll inside their box, with a shadow at the edge that goes on.
    if (width == 420) {
      EXPECT_GT(seen["cutTables"].get<int>(), 0) << seen.dump();
    }
    EXPECT_EQ(seen["cutTablesWithoutHint"], 0) << seen.dump();
    EXPECT_EQ(seen["completions"], 1) << seen.dump();
    EXPECT_EQ(seen["completionMisaligned"], 0) << seen.dump();
    const std::vector<std::string> sections = seen["sections"];
    for (const char* wanted :
         {"Datasets", "Benchmark leakage", "rooms <&> \"quoted\"", "Funnel", "Pairs", "Crops",
          "Gallery by score", "Scenes", "Training", "Stage runs", "Provenance"})
      EXPECT_NE(std::find(sections.begin(), sections.end(), wanted), sections.end())
          << "missing section " << wanted << " in " << seen["sections"].dump();
    EXPECT_TRUE(fs::exists(shot)) << shot;
  }
  // Before any pair: the page says so instead of drawing empty plots, and still fits.
  const std::string early = dir.File("early.sqlite");
  test::RunStagesOn(early, {{"ingest", {"--manifest", dir.File("manifest.yaml")}},
                            {"report", {"--out", dir.File("early.html")}}});
  if (HasFatalFailure()) return;
  EXPECT_NE(ReadFileToString(dir.File("early.html")).find("No candidate pairs in this dataset"),
            std::string::npos);
  const nlohmann::json seen =
      LookAt(dir, dir.File("early.html"), 420, (artifacts / "report-early-420.png").string());
  EXPECT_LE(seen.value("scrollWidth", 10000), 420) << seen.dump();
  EXPECT_EQ(seen.value("plotsWithoutAxes", -1), 0) << seen.dump();
  EXPECT_TRUE(seen.value("errors", nlohmann::json::array()).empty()) << seen.dump();
}

}  // namespace
}  // namespace xvc
