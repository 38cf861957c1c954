#include "stages/runtime/report.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <sstream>

#include "geometry/file_util.h"
#include "stages/runtime/benchmark_scenes.h"
#include "stages/runtime/json_text.h"
#include "stages/runtime/stage.h"
#include "stages/runtime/version.h"

namespace xvc {
namespace {

struct Histogram {
  double lo, hi;
  std::vector<int64_t> candidates, selected;
  Histogram(double lo_in, double hi_in, int bins)
      : lo(lo_in), hi(hi_in), candidates(bins, 0), selected(bins, 0) {}
  void Add(double value, bool is_selected) {
    const int bins = static_cast<int>(candidates.size());
    int b = static_cast<int>(std::floor((value - lo) / (hi - lo) * bins));
    b = std::clamp(b, 0, bins - 1);
    ++candidates[b];
    if (is_selected) ++selected[b];
  }
  nlohmann::json ToJson() const {
    return {{"lo", lo}, {"hi", hi}, {"candidates", candidates}, {"selected", selected}};
  }
};

std::string Escape(const std::string& text) {
  std::string out;
  for (char c : text) {
    switch (c) {
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '&':
        out += "&amp;";
        break;
      case '"':
        out += "&quot;";
        break;
      case '\'':
        out += "&#39;";
        break;
      default:
        out += c;
    }
  }
  return out;
}

// A bar chart of candidates (grey) with selected pairs (blue) in front, normalised separately so
// both shapes show; axis labels at both ends and the middle.
std::string HistogramSvg(const nlohmann::json& h, const std::string& title) {
  const std::vector<int64_t> candidates = h["candidates"].get<std::vector<int64_t>>();
  const std::vector<int64_t> selected = h["selected"].get<std::vector<int64_t>>();
  const double lo = h["lo"], hi = h["hi"];
  const int width = 420, height = 180, left = 46, bottom = 30, top = 30;
  const int plot_w = width - left - 10, plot_h = height - bottom - top;
  int64_t max_c = 1, max_s = 1, total_c = 0, total_s = 0;
  for (auto v : candidates) {
    max_c = std::max(max_c, v);
    total_c += v;
  }
  for (auto v : selected) {
    max_s = std::max(max_s, v);
    total_s += v;
  }
  std::ostringstream svg;
  svg << "<svg xmlns='http://www.w3.org/2000/svg' width='" << width << "' height='" << height
      << "' role='img' aria-label='" << Escape(title) << "'>";
  svg << "<text x='4' y='14' font-size='12' font-family='sans-serif'>" << Escape(title)
      << " (candidates " << total_c << ", selected " << total_s << ")</text>";
  const double bar = static_cast<double>(plot_w) / candidates.size();
  for (size_t b = 0; b < candidates.size(); ++b) {
    const double hc = plot_h * static_cast<double>(candidates[b]) / max_c;
    const double hs = plot_h * static_cast<double>(selected[b]) / max_s;
    char rect[256];
    std::snprintf(
        rect, sizeof(rect),
        "<rect x='%.1f' y='%.1f' width='%.1f' height='%.1f' fill='#bbb'><title>%lld</title></rect>",
        left + b * bar, top + plot_h - hc, bar * 0.95, hc, static_cast<long long>(candidates[b]));
    svg << rect;
    std::snprintf(rect, sizeof(rect),
                  "<rect x='%.1f' y='%.1f' width='%.1f' height='%.1f' fill='#2a6fdb' "
                  "opacity='0.8'><title>%lld selected</title></rect>",
                  left + b * bar + bar * 0.25, top + plot_h - hs, bar * 0.45, hs,
                  static_cast<long long>(selected[b]));
    svg << rect;
  }
  svg << "<text x='" << left - 4 << "' y='" << top + 9
      << "' font-size='10' text-anchor='end' fill='#777' "
         "font-family='sans-serif'>"
      << max_c << "</text><text x='" << left - 4 << "' y='" << top + 21
      << "' font-size='10' text-anchor='end' fill='#2a6fdb' font-family='sans-serif'>" << max_s
      << "</text>";
  svg << "<line x1='" << left << "' y1='" << top + plot_h << "' x2='" << left + plot_w << "' y2='"
      << top + plot_h << "' stroke='black'/>";
  for (int k = 0; k <= 2; ++k) {
    char label[64];
    std::snprintf(label, sizeof(label), "%g", lo + (hi - lo) * k / 2.0);
    svg << "<text x='" << left + plot_w * k / 2 << "' y='" << height - 10
        << "' font-size='11' text-anchor='middle' font-family='sans-serif'>" << label << "</text>";
  }
  svg << "</svg>";
  return svg.str();
}

// One distribution (counts per bin over [lo, hi]) as an SVG bar chart.
std::string CountsSvg(const std::vector<int64_t>& counts, double lo, double hi,
                      const std::string& title) {
  const int width = 420, height = 180, left = 46, bottom = 30, top = 30;
  const int plot_w = width - left - 10, plot_h = height - bottom - top;
  int64_t max_c = 1, total = 0;
  for (auto v : counts) {
    max_c = std::max(max_c, v);
    total += v;
  }
  std::ostringstream svg;
  svg << "<svg xmlns='http://www.w3.org/2000/svg' width='" << width << "' height='" << height
      << "' role='img' aria-label='" << Escape(title) << "'>";
  svg << "<text x='4' y='14' font-size='12' font-family='sans-serif'>" << Escape(title) << " ("
      << total << ")</text>";
  const double bar = static_cast<double>(plot_w) / std::max<size_t>(1, counts.size());
  for (size_t b = 0; b < counts.size(); ++b) {
    const double h = plot_h * static_cast<double>(counts[b]) / max_c;
    char rect[256];
    std::snprintf(rect, sizeof(rect),
                  "<rect x='%.1f' y='%.1f' width='%.1f' height='%.1f' "
                  "fill='#2a6fdb'><title>%lld</title></rect>",
                  left + b * bar, top + plot_h - h, bar * 0.9, h,
                  static_cast<long long>(counts[b]));
    svg << rect;
  }
  svg << "<text x='" << left - 4 << "' y='" << top + 9
      << "' font-size='10' text-anchor='end' font-family='sans-serif'>" << max_c << "</text>";
  svg << "<line x1='" << left << "' y1='" << top + plot_h << "' x2='" << left + plot_w << "' y2='"
      << top + plot_h << "' stroke='black'/>";
  for (int k = 0; k <= 2; ++k) {
    char label[64];
    std::snprintf(label, sizeof(label), "%g", lo + (hi - lo) * k / 2.0);
    svg << "<text x='" << left + plot_w * k / 2 << "' y='" << height - 10
        << "' font-size='11' text-anchor='middle' font-family='sans-serif'>" << label << "</text>";
  }
  svg << "</svg>";
  return svg.str();
}

std::vector<int64_t> Bin(const std::vector<double>& values, double lo, double hi, int bins) {
  std::vector<int64_t> counts(bins, 0);
  for (double v : values)
    ++counts[std::clamp(static_cast<int>(std::floor((v - lo) / (hi - lo) * bins)), 0, bins - 1)];
  return counts;
}

std::string Base64(const std::string& bytes) {
  static const char* kAlphabet = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  out.reserve((bytes.size() + 2) / 3 * 4);
  for (size_t i = 0; i < bytes.size(); i += 3) {
    const uint32_t b0 = static_cast<unsigned char>(bytes[i]);
    const uint32_t b1 = i + 1 < bytes.size() ? static_cast<unsigned char>(bytes[i + 1]) : 0;
    const uint32_t b2 = i + 2 < bytes.size() ? static_cast<unsigned char>(bytes[i + 2]) : 0;
    const uint32_t n = (b0 << 16) | (b1 << 8) | b2;
    out += kAlphabet[(n >> 18) & 63];
    out += kAlphabet[(n >> 12) & 63];
    out += i + 1 < bytes.size() ? kAlphabet[(n >> 6) & 63] : '=';
    out += i + 2 < bytes.size() ? kAlphabet[n & 63] : '=';
  }
  return out;
}

// Crop statistics of one dataset, and a gallery of up to `gallery` extracted crop pairs spread
// evenly over the crops.
nlohmann::json CropStatistics(Catalogue* catalogue, const DatasetRecord& dataset, int bins,
                              int gallery) {
  nlohmann::json crops;
  std::map<std::string, int64_t> pair_status;
  Statement pairs = catalogue->db().Prepare(
      "SELECT c.status, c.reason, COUNT(*) FROM crop_pairs c JOIN pairs p USING (pair_id) JOIN "
      "scenes s ON s.scene_id = p.scene_id WHERE s.dataset_id = ?1 GROUP BY 1, 2 ORDER BY 1, 2");
  pairs.Bind(1, dataset.dataset_id);
  int64_t pairs_ok = 0;
  nlohmann::json skipped = nlohmann::json::object();
  while (pairs.Step()) {
    if (pairs.ColumnText(0) == "ok")
      pairs_ok += pairs.ColumnInt(2);
    else
      skipped[pairs.ColumnText(1)] = pairs.ColumnInt(2);
  }
  std::vector<double> quality, true_share, side1, precision, covisible;
  std::map<int, int64_t> rotations;
  int64_t extracted = 0;
  struct Sample {
    std::string scene, path1, path2;
    double quality, true_share;
    int rotation;
  };
  std::vector<Sample> samples;
  Statement rows = catalogue->db().Prepare(
      "SELECT s.name, c.quality, c.true_share, c.rotation, c.r1 - c.l1, c.path1, c.path2, "
      "c.track_precision, c.track_covisible FROM crops c JOIN pairs p USING (pair_id) JOIN scenes "
      "s "
      "ON s.scene_id = p.scene_id WHERE s.dataset_id = ?1 ORDER BY c.crop_id");
  rows.Bind(1, dataset.dataset_id);
  while (rows.Step()) {
    quality.push_back(rows.ColumnDouble(1));
    if (!rows.ColumnIsNull(2)) true_share.push_back(rows.ColumnDouble(2));
    if (!rows.ColumnIsNull(7)) precision.push_back(rows.ColumnDouble(7));
    if (!rows.ColumnIsNull(8)) covisible.push_back(rows.ColumnDouble(8));
    ++rotations[static_cast<int>(rows.ColumnInt(3))];
    side1.push_back(static_cast<double>(rows.ColumnInt(4)));
    if (!rows.ColumnIsNull(5) && !rows.ColumnIsNull(6)) {
      ++extracted;
      samples.push_back({rows.ColumnText(0), rows.ColumnText(5), rows.ColumnText(6),
                         rows.ColumnDouble(1), rows.ColumnIsNull(2) ? -1.0 : rows.ColumnDouble(2),
                         static_cast<int>(rows.ColumnInt(3))});
    }
  }
  if (quality.empty() && skipped.empty()) return nullptr;
  crops["pairs_with_crops"] = pairs_ok;
  crops["pairs_skipped"] = skipped;
  int64_t pairs_cut = pairs_ok;
  for (const auto& [reason, count] : skipped.items()) pairs_cut += count.get<int64_t>();
  crops["pairs_cut"] = pairs_cut;
  crops["crops_per_pair"] = pairs_cut > 0 ? static_cast<double>(quality.size()) / pairs_cut : 0.0;
  crops["crops"] = quality.size();
  crops["extracted"] = extracted;
  nlohmann::json rotation_counts = nlohmann::json::object();
  for (const auto& [rotation, count] : rotations) rotation_counts[std::to_string(rotation)] = count;
  crops["rotations"] = rotation_counts;
  crops["quality_histogram"] = Bin(quality, 0, 1, bins);
  auto quantiles = [](std::vector<double> v) -> nlohmann::json {
    if (v.empty()) return nullptr;
    std::sort(v.begin(), v.end());
    double sum = 0;
    for (double x : v) sum += x;
    return {{"min", v.front()},
            {"p10", v[v.size() / 10]},
            {"median", v[v.size() / 2]},
            {"mean", sum / v.size()},
            {"max", v.back()}};
  };
  crops["quality"] = quantiles(quality);
  crops["crop_side_px"] = quantiles(side1);
  crops["true_share"] = quantiles(true_share);
  crops["true_share_histogram"] = Bin(true_share, 0, 1, bins);
  crops["track_precision"] = quantiles(precision);
  crops["track_precision_histogram"] = Bin(precision, 0, 1, bins);
  crops["track_precision_below_half"] =
      precision.empty() ? 0.0
                        : static_cast<double>(std::count_if(precision.begin(), precision.end(),
                                                            [](double x) { return x < 0.5; })) /
                              precision.size();
  crops["track_covisible"] = quantiles(covisible);
  // How the overlap model's IoU of the pairs that went through the crop stage relates to the SfM
  // tracks their images share (ball IoU overstates the overlap of sparse web-photo models).
  {
    Statement shared = catalogue->db().Prepare(
        "SELECT p.iou, c.shared_tracks FROM crop_pairs c JOIN pairs p USING (pair_id) JOIN scenes "
        "s "
        "ON s.scene_id = p.scene_id WHERE s.dataset_id = ?1 AND c.source LIKE '%tracks%'");
    shared.Bind(1, dataset.dataset_id);
    std::vector<double> iou_weak, iou_strong, tracks;
    while (shared.Step()) {
      const int64_t n = shared.ColumnInt(1);
      tracks.push_back(static_cast<double>(n));
      (n < 30 ? iou_weak : iou_strong).push_back(shared.ColumnDouble(0));
    }
    if (!tracks.empty()) {
      crops["shared_tracks"] = quantiles(tracks);
      crops["pairs_under_30_tracks"] = iou_weak.size();
      crops["iou_under_30_tracks"] = quantiles(iou_weak);
      crops["iou_30_tracks_or_more"] = quantiles(iou_strong);
    }
  }
  nlohmann::json shown = nlohmann::json::array();
  const size_t count = std::min<size_t>(samples.size(), static_cast<size_t>(gallery));
  for (size_t k = 0; k < count; ++k) {
    const Sample& sample = samples[k * samples.size() / count];
    shown.push_back({{"scene", sample.scene},
                     {"path1", sample.path1},
                     {"path2", sample.path2},
                     {"quality", sample.quality},
                     {"true_share", sample.true_share},
                     {"rotation", sample.rotation}});
  }
  crops["gallery"] = shown;
  return crops;
}

std::string GalleryHtml(const nlohmann::json& gallery) {
  std::ostringstream html;
  html << "<div class='gallery'>";
  for (const auto& g : gallery) {
    html << "<figure>";
    for (const char* key : {"path1", "path2"}) {
      std::string bytes;
      try {
        bytes = ReadFileToString(g[key].get<std::string>());
      } catch (const std::exception&) {
        html << "<span class='missing'>missing: " << Escape(g[key]) << "</span>";
        continue;
      }
      html << "<img width='160' height='160' alt='" << Escape(g[key])
           << "' src='data:image/jpeg;base64," << Base64(bytes) << "'>";
    }
    char caption[160];
    std::snprintf(
        caption, sizeof(caption), "quality %.2f%s, rotation %d", g["quality"].get<double>(),
        g["true_share"].get<double>() >= 0
            ? (", true share " + std::to_string(g["true_share"].get<double>()).substr(0, 4)).c_str()
            : "",
        g["rotation"].get<int>());
    html << "<figcaption>" << Escape(g["scene"]) << ": " << caption << "</figcaption></figure>";
  }
  html << "</div>\n";
  return html.str();
}

}  // namespace

std::string ReportOptions::Check() const {
  if (html_path.empty()) return "--out is required";
  if (bins < 2 || bins > 200) return "--bins must be in [2, 200], got " + std::to_string(bins);
  if (gallery < 0) return "--gallery must be >= 0, got " + std::to_string(gallery);
  return "";
}

nlohmann::json BuildReport(Catalogue* catalogue, const ReportOptions& options) {
  nlohmann::json report;
  report["catalogue"] = catalogue->path();
  report["generated"] = NowIso8601();
  report["schema_version"] = catalogue->SchemaVersion();
  report["xvc_version"] = XvcVersion();
  {
    Statement written = catalogue->db().Prepare("SELECT value FROM meta WHERE key = 'xvc_version'");
    report["catalogue_written_by"] =
        written.Step() ? written.ColumnText(0) : std::string("unknown");
  }
  nlohmann::json datasets = nlohmann::json::array();
  for (const DatasetRecord& dataset : catalogue->Datasets()) {
    Histogram iou(0, 1, options.bins), angle(0, 180, 36), score(0, 1, options.bins);
    nlohmann::json scenes = nlohmann::json::array();
    int64_t images_total = 0, candidates_total = 0, selected_total = 0, failed = 0;
    for (const SceneRecord& scene : catalogue->Scenes(dataset.name)) {
      Statement count_images =
          catalogue->db().Prepare("SELECT COUNT(*) FROM images WHERE scene_id = ?1");
      count_images.Bind(1, scene.scene_id);
      count_images.Step();
      const int64_t num_images = count_images.ColumnInt(0);
      int64_t num_candidates = 0, num_selected = 0;
      Statement pairs = catalogue->db().Prepare(
          "SELECT iou, angle_deg, score, selected FROM pairs WHERE scene_id = ?1");
      pairs.Bind(1, scene.scene_id);
      while (pairs.Step()) {
        const bool selected = pairs.ColumnInt(3) != 0;
        iou.Add(pairs.ColumnDouble(0), selected);
        angle.Add(pairs.ColumnDouble(1), selected);
        score.Add(pairs.ColumnDouble(2), selected);
        ++num_candidates;
        num_selected += selected;
      }
      nlohmann::json info = nlohmann::json::parse(scene.info, nullptr, false);
      scenes.push_back({{"name", scene.name},
                        {"status", scene.status},
                        {"failed_stage", scene.failed_stage},
                        {"failure_reason", scene.failure_reason},
                        {"images", num_images},
                        {"candidate_pairs", num_candidates},
                        {"selected_pairs", num_selected},
                        {"ingest", info.is_discarded() ? nlohmann::json::object() : info}});
      images_total += num_images;
      candidates_total += num_candidates;
      selected_total += num_selected;
      failed += scene.status != "ok";
    }
    // Leakage: scenes excluded as benchmark test scenes (not mined), and scenes in the catalogue
    // whose names are known test scenes (of the kind; any kind for imported crops, whose dataset
    // kind is unknown), e.g. NAVER's released MegaDepth crops imported here.
    nlohmann::json leakage = {{"excluded", nlohmann::json::array()},
                              {"present", nlohmann::json::array()}};
    for (const auto& [scene, reason] : catalogue->ExcludedScenes(dataset.name))
      leakage["excluded"].push_back({{"scene", scene}, {"reason", reason}});
    for (const auto& s : scenes) {
      const std::string name = s["name"].get<std::string>();
      const BenchmarkScene* known = BenchmarkSceneOf(dataset.kind, name);
      if (!known && dataset.kind == kImportedCropsKind) {
        for (const BenchmarkScene& b : KnownBenchmarkScenes())
          if (!known) known = BenchmarkSceneOf(b.kind, name);
      }
      if (known)
        leakage["present"].push_back({{"scene", name},
                                      {"benchmark", known->benchmark},
                                      {"source", known->source},
                                      {"selected_pairs", s["selected_pairs"]}});
    }
    datasets.push_back(
        {{"name", dataset.name},
         {"kind", dataset.kind},
         {"leakage", leakage},
         {"root", dataset.root},
         {"scenes", scenes},
         {"num_scenes", scenes.size()},
         {"failed_scenes", failed},
         {"images", images_total},
         {"candidate_pairs", candidates_total},
         {"selected_pairs", selected_total},
         {"histograms",
          {{"iou", iou.ToJson()}, {"angle_deg", angle.ToJson()}, {"score", score.ToJson()}}},
         {"crops", CropStatistics(catalogue, dataset, options.bins, options.gallery)}});
  }
  report["datasets"] = datasets;
  nlohmann::json stages = nlohmann::json::array();
  Statement runs = catalogue->db().Prepare(
      "SELECT stage, status, COUNT(*), MIN(started), MAX(finished) FROM stage_runs GROUP BY stage, "
      "status ORDER BY stage, status");
  while (runs.Step()) {
    stages.push_back({{"stage", runs.ColumnText(0)},
                      {"status", runs.ColumnText(1)},
                      {"units", runs.ColumnInt(2)},
                      {"first_started", runs.ColumnText(3)},
                      {"last_finished", runs.ColumnText(4)}});
  }
  report["stage_runs"] = stages;
  return report;
}

std::string RenderReportHtml(const nlohmann::json& report) {
  std::ostringstream html;
  html
      << "<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'><title>xvc "
         "report</title><style>"
         "body{font-family:sans-serif;margin:2em;max-width:1200px}table{border-collapse:collapse;"
         "margin:1em 0}"
         "td,th{border:1px solid #ccc;padding:3px "
         "8px;text-align:right}th{background:#eee}td.l,th.l{text-align:left}"
         "tr.failed "
         "td{background:#fde}.plots{display:flex;flex-wrap:wrap;gap:1em}"
         ".gallery{display:flex;flex-wrap:wrap;gap:1em}figure{margin:0}figure img{margin-right:2px}"
         "figcaption{font-size:11px;color:#555}</style></head><body>\n";
  html << "<h1>xvc pair-mining report</h1><p>Catalogue <code>" << Escape(report["catalogue"])
       << "</code>, generated " << Escape(report["generated"]) << " by xvc "
       << Escape(report["xvc_version"]) << ", schema version " << report["schema_version"]
       << ", last written by xvc " << Escape(report["catalogue_written_by"]) << ".</p>\n";
  html << "<h2>Datasets</h2><table><tr><th class='l'>dataset</th><th "
          "class='l'>kind</th><th>scenes</th><th>failed</th>"
          "<th>images</th><th>candidate pairs</th><th>selected pairs</th></tr>\n";
  for (const auto& d : report["datasets"]) {
    html << "<tr><td class='l'>" << Escape(d["name"]) << "</td><td class='l'>" << Escape(d["kind"])
         << "</td><td>" << d["num_scenes"] << "</td><td>" << d["failed_scenes"] << "</td><td>"
         << d["images"] << "</td><td>" << d["candidate_pairs"] << "</td><td>" << d["selected_pairs"]
         << "</td></tr>\n";
  }
  html << "</table>\n";
  // Benchmark leakage: known test scenes, excluded or (a leak) in the catalogue.
  html << "<h2>Benchmark leakage</h2>";
  bool any_leak_row = false;
  std::ostringstream rows;
  for (const auto& d : report["datasets"]) {
    for (const auto& e : d["leakage"]["excluded"]) {
      rows << "<tr><td class='l'>" << Escape(d["name"]) << "</td><td class='l'>"
           << Escape(e["scene"]) << "</td><td class='l'>" << Escape(e["reason"])
           << "</td><td class='l'>excluded, not mined</td></tr>\n";
      any_leak_row = true;
    }
    for (const auto& p : d["leakage"]["present"]) {
      rows << "<tr class='failed'><td class='l'>" << Escape(d["name"]) << "</td><td class='l'>"
           << Escape(p["scene"]) << "</td><td class='l'>test scene of " << Escape(p["benchmark"])
           << " (" << Escape(p["source"]) << ")</td><td class='l'><b>in the catalogue</b>, "
           << p["selected_pairs"] << " selected pairs</td></tr>\n";
      any_leak_row = true;
    }
  }
  if (any_leak_row) {
    html << "<table><tr><th class='l'>dataset</th><th class='l'>scene</th><th "
            "class='l'>why</th><th class='l'>state</th></tr>\n"
         << rows.str() << "</table>\n";
  } else {
    html << "<p>No scene of these datasets is a known benchmark test scene.</p>\n";
  }
  for (const auto& d : report["datasets"]) {
    html << "<h2>" << Escape(d["name"]) << "</h2><div class='plots'>"
         << HistogramSvg(d["histograms"]["iou"], "IoU")
         << HistogramSvg(d["histograms"]["angle_deg"], "viewpoint angle (deg)")
         << HistogramSvg(d["histograms"]["score"], "score") << "</div>\n";
    if (!d["crops"].is_null()) {
      const auto& c = d["crops"];
      if (c["crops"].get<int64_t>() == 0)
        html << "<p class='warning'><b>Warning:</b> " << c["pairs_cut"]
             << " selected pairs went through the crop stage and none yielded a crop (reasons "
                "below).</p>";
      char yield[160];
      std::snprintf(yield, sizeof(yield), " (%.2f crop pairs per selected pair)",
                    c["crops_per_pair"].get<double>());
      html << "<h3>Crops</h3><p>" << c["crops"] << " crop pairs from " << c["pairs_with_crops"]
           << " of " << c["pairs_cut"] << " pairs" << yield << ", " << c["extracted"]
           << " extracted. Rotations:";
      for (const auto& [rotation, count] : c["rotations"].items())
        html << " " << Escape(rotation) << "&deg; &times;" << count;
      html << ".";
      if (!c["pairs_skipped"].empty()) {
        html << " Pairs skipped:";
        for (const auto& [reason, count] : c["pairs_skipped"].items())
          html << " " << Escape(reason) << " &times;" << count << ";";
      }
      html << "</p>";
      if (!c["true_share"].is_null()) {
        char line[256];
        std::snprintf(
            line, sizeof(line),
            "<p>Ground truth (share of crop-1 pixels whose true match lies inside crop 2, "
            "not occluded): min %.3f, 10th percentile %.3f, median %.3f, mean %.3f.</p>",
            c["true_share"]["min"].get<double>(), c["true_share"]["p10"].get<double>(),
            c["true_share"]["median"].get<double>(), c["true_share"]["mean"].get<double>());
        html << line;
      }
      if (!c["track_precision"].is_null()) {
        char line[512];
        std::snprintf(
            line, sizeof(line),
            "<p>Held-out SfM observations (share of crop 1's co-visible observations whose "
            "image-2 observation lies inside crop 2): min %.3f, 10th percentile %.3f, median "
            "%.3f, mean %.3f; %.1f %% of crops below 0.5. Co-visible share (what a sparse model "
            "lets any crop reach): median %.3f.</p>",
            c["track_precision"]["min"].get<double>(), c["track_precision"]["p10"].get<double>(),
            c["track_precision"]["median"].get<double>(),
            c["track_precision"]["mean"].get<double>(),
            100 * c["track_precision_below_half"].get<double>(),
            c["track_covisible"].is_null() ? 0.0 : c["track_covisible"]["median"].get<double>());
        html << line;
      }
      if (c.contains("shared_tracks")) {
        char line[512];
        auto median = [&](const char* key) {
          return c[key].is_null() ? 0.0 : c[key]["median"].get<double>();
        };
        std::snprintf(
            line, sizeof(line),
            "<p>SfM tracks shared by the pairs' images: median %.0f; %d pairs share fewer "
            "than 30 (their median overlap IoU %.2f, against %.2f for the others). "
            "<code>xvc-select --min-shared-tracks N</code> keeps such pairs out of the "
            "selection.</p>",
            median("shared_tracks"), c["pairs_under_30_tracks"].get<int>(),
            median("iou_under_30_tracks"), median("iou_30_tracks_or_more"));
        html << line;
      }
      html << "<div class='plots'>"
           << CountsSvg(c["quality_histogram"].get<std::vector<int64_t>>(), 0, 1,
                        "crop fit inlier share")
           << (c["true_share"].is_null()
                   ? std::string()
                   : CountsSvg(c["true_share_histogram"].get<std::vector<int64_t>>(), 0, 1,
                               "true share (ground truth)"))
           << (c["track_precision"].is_null()
                   ? std::string()
                   : CountsSvg(c["track_precision_histogram"].get<std::vector<int64_t>>(), 0, 1,
                               "precision on held-out SfM tracks"))
           << "</div>\n";
      if (!c["gallery"].empty()) html << GalleryHtml(c["gallery"]);
    }
    html << "<table><tr><th class='l'>scene</th><th "
            "class='l'>status</th><th>images</th><th>candidates</th>"
            "<th>selected</th><th>frames listed</th><th>without pose</th><th "
            "class='l'>failure</th></tr>\n";
    for (const auto& s : d["scenes"]) {
      const bool failed = s["status"] != "ok";
      html << "<tr" << (failed ? " class='failed'" : "") << "><td class='l'>" << Escape(s["name"])
           << "</td><td class='l'>" << Escape(s["status"]) << "</td><td>" << s["images"]
           << "</td><td>" << s["candidate_pairs"] << "</td><td>" << s["selected_pairs"]
           << "</td><td>" << s["ingest"].value("frames_listed", 0) << "</td><td>"
           << s["ingest"].value("frames_without_pose", 0) << "</td><td class='l'>"
           << (failed ? Escape(s["failed_stage"].get<std::string>() + ": " +
                               s["failure_reason"].get<std::string>())
                      : "")
           << "</td></tr>\n";
    }
    html << "</table>\n";
  }
  html << "<h2>Stage runs</h2><table><tr><th class='l'>stage</th><th "
          "class='l'>status</th><th>units</th>"
          "<th class='l'>first started</th><th class='l'>last finished</th></tr>\n";
  for (const auto& r : report["stage_runs"]) {
    html << "<tr><td class='l'>" << Escape(r["stage"]) << "</td><td class='l'>"
         << Escape(r["status"]) << "</td><td>" << r["units"] << "</td><td class='l'>"
         << Escape(r["first_started"]) << "</td><td class='l'>" << Escape(r["last_finished"])
         << "</td></tr>\n";
  }
  html << "</table>\n<p>Figures as JSON beside this page. Grey: candidate pairs; blue: selected "
          "pairs (each "
          "normalised to its own maximum, written at the left of each plot's "
          "top).</p></body></html>\n";
  return html.str();
}

std::string WriteReport(Catalogue* catalogue, const ReportOptions& options) {
  const nlohmann::json report = BuildReport(catalogue, options);
  const std::string json_path =
      std::filesystem::path(options.html_path).replace_extension(".json").string();
  WriteFileAtomically(json_path, JsonText(report, 2));
  WriteFileAtomically(options.html_path, RenderReportHtml(report));
  return json_path;
}

}  // namespace xvc
