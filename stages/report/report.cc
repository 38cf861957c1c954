#include "stages/report/report.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <sstream>
#include <thread>

#include "geometry/error.h"
#include "geometry/file_util.h"
#include "geometry/image_check.h"
#include "stages/catalogue/json_text.h"
#include "stages/catalogue/version.h"
#include "stages/manifest/benchmark_scenes.h"
#include "stages/report/evaluation.h"
#include "stages/report/html_util.h"

namespace xvc {
namespace {

// The bin of `value` in [lo, hi) cut into `bins` (values outside go to the first or last bin), or
// -1 for a value that is not finite (left out of every plot, and counted).
int BinOf(double value, double lo, double hi, int bins) {
  if (!std::isfinite(value)) return -1;
  const double at = std::floor((value - lo) / (hi - lo) * bins);
  return static_cast<int>(std::clamp(at, 0.0, static_cast<double>(bins - 1)));
}

struct Histogram {
  double lo, hi;
  std::vector<int64_t> candidates, selected;
  Histogram(double lo_in, double hi_in, int bins)
      : lo(lo_in), hi(hi_in), candidates(bins, 0), selected(bins, 0) {}
  void Add(double value, bool is_selected) {
    const int b = BinOf(value, lo, hi, static_cast<int>(candidates.size()));
    if (b < 0) return;
    ++candidates[b];
    if (is_selected) ++selected[b];
  }
  nlohmann::json ToJson() const {
    return {{"lo", lo}, {"hi", hi}, {"candidates", candidates}, {"selected", selected}};
  }
};

using html::Escape;

// Seconds since the epoch of an ISO 8601 UTC time as xvc writes it (2026-12-17T10:08:18.314Z); 0
// when it does not parse.
double IsoSeconds(const std::string& text) {
  std::tm utc{};
  int millis = 0;
  if (std::sscanf(text.c_str(), "%d-%d-%dT%d:%d:%d.%dZ", &utc.tm_year, &utc.tm_mon, &utc.tm_mday,
                  &utc.tm_hour, &utc.tm_min, &utc.tm_sec, &millis) < 6)
    return 0;
  utc.tm_year -= 1900;
  utc.tm_mon -= 1;
  return static_cast<double>(timegm(&utc)) + millis / 1000.0;
}

std::string Number(double value) {
  char text[32];
  std::snprintf(text, sizeof(text), "%g", value);
  return text;
}

// An axis tick: whole numbers on axes spanning 100 or more, else three significant digits.
std::string Tick(double value, double span) {
  char text[32];
  if (span >= 100)
    std::snprintf(text, sizeof(text), "%.0f", value);
  else
    std::snprintf(text, sizeof(text), "%.3g", value);
  return text;
}

// The plotting area of a chart (SVG user units) and its two axes, shared by every chart.
struct PlotFrame {
  int width, height;
  double left, top, plot_w, plot_h;
  PlotFrame(int width_in, int height_in, int top_in)
      : width(width_in),
        height(height_in),
        left(52),
        top(top_in),
        plot_w(width_in - 52 - 12),
        plot_h(height_in - top_in - 44) {}
};
using AxisTicks = std::vector<std::pair<double, std::string>>;  // pixel position, label

// The y axis: a grid line and label at each tick (pixel rows), and the title turned upright.
std::string YAxisSvg(const PlotFrame& f, const AxisTicks& ticks, const std::string& title) {
  std::ostringstream svg;
  svg << "<g class='axis y' font-size='10' text-anchor='end'>";
  for (const auto& [y, label] : ticks)
    svg << "<line x1='" << f.left << "' x2='" << f.left + f.plot_w << "' y1='" << y << "' y2='" << y
        << "' stroke='#e4e4e4'/><text x='" << f.left - 4 << "' y='" << y + 3 << "'>" << label
        << "</text>";
  svg << "<text transform='translate(12," << f.top + f.plot_h / 2
      << ") rotate(-90)' text-anchor='middle' font-size='11'>" << Escape(title) << "</text></g>";
  return svg.str();
}

// The x axis with both axis lines, a tick mark and label at each tick (pixel columns), and the
// title.
std::string XAxisSvg(const PlotFrame& f, const AxisTicks& ticks, const std::string& title) {
  const double bottom = f.top + f.plot_h;
  std::ostringstream svg;
  svg << "<g class='axis x' font-size='10' text-anchor='middle'><line x1='" << f.left << "' x2='"
      << f.left + f.plot_w << "' y1='" << bottom << "' y2='" << bottom
      << "' stroke='#333'/><line x1='" << f.left << "' x2='" << f.left << "' y1='" << f.top
      << "' y2='" << bottom << "' stroke='#333'/>";
  for (const auto& [x, label] : ticks)
    svg << "<line x1='" << x << "' x2='" << x << "' y1='" << bottom << "' y2='" << bottom + 4
        << "' stroke='#333'/><text x='" << x << "' y='" << bottom + 15 << "'>" << label
        << "</text>";
  svg << "<text x='" << f.left + f.plot_w / 2 << "' y='" << f.height - 6 << "' font-size='11'>"
      << Escape(title) << "</text></g>";
  return svg.str();
}

// A bar chart with axes, as responsive inline SVG (it scales down with its container): one or two
// series of counts per bin over [lo, hi] on one shared y scale (so 14 looks smaller than 119),
// x ticks at five bin edges, y ticks at 0, half and the maximum with grid lines, both axes titled,
// and optionally a threshold drawn as a dashed vertical line with its label.
struct Series {
  std::string name, colour;
  std::vector<int64_t> counts;
};
std::string BarChartSvg(const std::string& title, const std::string& x_title, double lo, double hi,
                        const std::vector<Series>& series, std::optional<double> threshold = {},
                        const std::string& threshold_label = "",
                        const std::string& y_title = "pairs", bool integer_bins = false) {
  const PlotFrame f(460, 230, 34);
  const double left = f.left, top = f.top, plot_w = f.plot_w, plot_h = f.plot_h;
  int64_t max_count = 0;
  size_t bins = 0;
  for (const Series& s : series) {
    bins = std::max(bins, s.counts.size());
    for (const int64_t c : s.counts) max_count = std::max(max_count, c);
  }
  std::ostringstream svg;
  svg << "<svg class='plot' viewBox='0 0 " << f.width << " " << f.height
      << "' xmlns='http://www.w3.org/2000/svg' role='img' aria-label='" << Escape(title)
      << "'><text x='4' y='15' font-size='13' font-weight='bold'>" << Escape(title) << "</text>";
  // Legend with totals.
  double legend_x = left;
  for (const Series& s : series) {
    int64_t total = 0;
    for (const int64_t c : s.counts) total += c;
    svg << "<rect x='" << legend_x << "' y='21' width='10' height='8' fill='" << s.colour
        << "'/><text x='" << legend_x + 13 << "' y='29' font-size='11'>" << Escape(s.name) << " ("
        << total << ")</text>";
    legend_x += 150;
  }
  const double y_max = std::max<int64_t>(1, max_count);
  auto y_of = [&](double count) { return top + plot_h - plot_h * count / y_max; };
  AxisTicks y_ticks;
  for (const double tick : {0.0, std::round(y_max / 2), y_max})
    y_ticks.emplace_back(y_of(tick), Number(tick));
  svg << YAxisSvg(f, y_ticks, y_title);
  const double bar = plot_w / std::max<size_t>(1, bins);
  for (size_t k = 0; k < series.size(); ++k) {
    const Series& s = series[k];
    const double inset = k == 0 ? 0.04 : 0.28;  // later series drawn narrower, in front
    for (size_t b = 0; b < s.counts.size(); ++b) {
      if (s.counts[b] == 0) continue;
      // A bin of whole numbers (bin b holds the value b) is named by its value, not a range.
      // (Built by appending: `"[" + Number(...)` trips GCC 12's false -Wrestrict, PR 105651.)
      std::string range;
      if (integer_bins) {
        range = std::to_string(static_cast<long long>(lo) + static_cast<long long>(b));
      } else {
        range.push_back('[');
        range.append(Number(lo + (hi - lo) * b / bins));
        range.append(", ");
        range.append(Number(lo + (hi - lo) * (b + 1) / bins));
        range.push_back(')');
      }
      char rect[320];
      std::snprintf(rect, sizeof(rect),
                    "<rect x='%.1f' y='%.1f' width='%.1f' height='%.1f' fill='%s'><title>%s "
                    "%s: %lld</title></rect>",
                    left + (b + inset) * bar, y_of(static_cast<double>(s.counts[b])),
                    bar * (1 - 2 * inset), plot_h * s.counts[b] / y_max, s.colour.c_str(),
                    Escape(s.name).c_str(), Escape(range).c_str(),
                    static_cast<long long>(s.counts[b]));
      svg << rect;
    }
  }
  AxisTicks x_ticks;
  if (integer_bins) {
    // Whole values under their bars' centres, at most about six of them.
    const size_t step = std::max<size_t>(1, (bins + 5) / 6);
    for (size_t b = 0; b < std::max<size_t>(1, bins); b += step)
      x_ticks.emplace_back(left + (b + 0.5) * bar,
                           std::to_string(static_cast<long long>(lo) + static_cast<long long>(b)));
  } else {
    for (int k = 0; k <= 4; ++k)
      x_ticks.emplace_back(left + plot_w * k / 4, Tick(lo + (hi - lo) * k / 4, hi - lo));
  }
  svg << XAxisSvg(f, x_ticks, x_title);
  if (threshold && *threshold >= lo && *threshold <= hi) {
    const double x = left + plot_w * (*threshold - lo) / (hi - lo);
    svg << "<g class='threshold'><line x1='" << x << "' x2='" << x << "' y1='" << top << "' y2='"
        << top + plot_h << "' stroke='#c0392b' stroke-dasharray='4 3'/><text x='" << x + 3
        << "' y='" << top + 10 << "' font-size='10' fill='#c0392b'>" << Escape(threshold_label)
        << "</text></g>";
  }
  svg << "</svg>";
  return svg.str();
}

// IoU against viewpoint angle: every candidate (grey) and the selected pairs (blue) over them.
std::string ScatterSvg(const nlohmann::json& points) {
  const PlotFrame f(460, 260, 24);
  std::ostringstream svg;
  svg << "<svg class='plot' viewBox='0 0 " << f.width << " " << f.height
      << "' xmlns='http://www.w3.org/2000/svg' role='img' aria-label='IoU against angle'>"
      << "<text x='4' y='15' font-size='13' font-weight='bold'>IoU against viewpoint angle "
         "(grey: candidates, blue: selected)</text>";
  double max_angle = 10;
  for (const auto& p : points) max_angle = std::max(max_angle, p[1].get<double>());
  max_angle = std::ceil(std::min(max_angle, 180.0) / 10) * 10;  // beyond 180 degrees: damage
  auto x_of = [&](double angle) { return f.left + f.plot_w * angle / max_angle; };
  auto y_of = [&](double iou) { return f.top + f.plot_h - f.plot_h * iou; };
  AxisTicks y_ticks, x_ticks;
  for (const double tick : {0.0, 0.5, 1.0}) y_ticks.emplace_back(y_of(tick), Number(tick));
  svg << YAxisSvg(f, y_ticks, "IoU");
  for (const bool selected : {false, true}) {
    for (const auto& p : points) {
      if (p[2].get<bool>() != selected) continue;
      char dot[160];
      std::snprintf(dot, sizeof(dot), "<circle cx='%.1f' cy='%.1f' r='%s' fill='%s'/>",
                    x_of(std::min(p[1].get<double>(), max_angle)),
                    y_of(std::clamp(p[0].get<double>(), 0.0, 1.0)), selected ? "2.6" : "1.6",
                    selected ? "#2a6fdb" : "#bbb");
      svg << dot;
    }
  }
  for (int k = 0; k <= 4; ++k)
    x_ticks.emplace_back(x_of(max_angle * k / 4), Number(max_angle * k / 4));
  svg << XAxisSvg(f, x_ticks, "viewpoint angle (degrees)") << "</svg>";
  return svg.str();
}

// The training loss against the step, with axes.
std::string LossChartSvg(const std::vector<double>& steps, const std::vector<double>& losses,
                         const std::string& title) {
  const PlotFrame f(460, 230, 24);
  double max_step = 1, max_loss = 1e-9;
  for (const double s : steps) max_step = std::max(max_step, s);
  for (const double l : losses) max_loss = std::max(max_loss, l);
  auto x_of = [&](double step) { return f.left + f.plot_w * step / max_step; };
  auto y_of = [&](double loss) { return f.top + f.plot_h - f.plot_h * loss / max_loss; };
  AxisTicks y_ticks, x_ticks;
  for (const double tick : {0.0, max_loss / 2, max_loss})
    y_ticks.emplace_back(y_of(tick), Number(std::round(tick * 1000) / 1000));
  for (int k = 0; k <= 4; ++k)
    x_ticks.emplace_back(x_of(max_step * k / 4), Number(std::round(max_step * k / 4)));
  std::ostringstream svg;
  svg << "<svg class='plot' viewBox='0 0 " << f.width << " " << f.height
      << "' xmlns='http://www.w3.org/2000/svg' role='img' aria-label='training loss'>"
      << "<text x='4' y='15' font-size='13' font-weight='bold'>" << Escape(title) << "</text>"
      << YAxisSvg(f, y_ticks, "loss") << "<polyline fill='none' stroke='#2a6fdb' "
      << "stroke-width='1.5' points='";
  for (size_t k = 0; k < steps.size() && k < losses.size(); ++k)
    svg << x_of(steps[k]) << "," << y_of(losses[k]) << " ";
  svg << "'/>" << XAxisSvg(f, x_ticks, "step") << "</svg>";
  return svg.str();
}

std::vector<int64_t> Bin(const std::vector<double>& values, double lo, double hi, int bins) {
  std::vector<int64_t> counts(bins, 0);
  for (double v : values)
    if (const int b = BinOf(v, lo, hi, bins); b >= 0) ++counts[b];
  return counts;
}

using html::Base64;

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
  std::vector<double> quality, true_share, side1, precision, covisible, projected;
  std::map<int, int64_t> rotations;
  int64_t extracted = 0;
  struct Sample {
    std::string scene, path1, path2;
    double quality, true_share;
    int rotation;
    double iou, angle_deg, score;
    std::string frame1, frame2;     // the pair's images in crop order (absolute)
    std::array<int, 4> box1, box2;  // l, t, r, b in each frame
  };
  std::vector<Sample> samples;
  std::map<int64_t, int64_t> crops_of_pair;
  Statement rows = catalogue->db().Prepare(
      "SELECT s.name, c.quality, c.true_share, c.rotation, c.r1 - c.l1, xvc_resolve(c.path1), "
      "xvc_resolve(c.path2), c.track_precision, c.track_covisible, p.iou, p.angle_deg, p.score, "
      "c.pair_id, i1.path, i2.path, COALESCE(cp.reversed, 0), c.l1, c.t1, c.r1, c.b1, c.l2, c.t2, "
      "c.r2, c.b2, c.projected_precision FROM crops c JOIN pairs p USING (pair_id) JOIN scenes s "
      "ON s.scene_id = "
      "p.scene_id JOIN images i1 ON i1.image_id = p.image1_id JOIN images i2 ON i2.image_id = "
      "p.image2_id LEFT JOIN crop_pairs cp ON cp.pair_id = c.pair_id WHERE s.dataset_id = ?1 "
      "ORDER BY c.crop_id");
  rows.Bind(1, dataset.dataset_id);
  while (rows.Step()) {
    quality.push_back(rows.ColumnDouble(1));
    if (!rows.ColumnIsNull(2)) true_share.push_back(rows.ColumnDouble(2));
    if (!rows.ColumnIsNull(7)) precision.push_back(rows.ColumnDouble(7));
    if (!rows.ColumnIsNull(8)) covisible.push_back(rows.ColumnDouble(8));
    if (!rows.ColumnIsNull(24)) projected.push_back(rows.ColumnDouble(24));
    ++rotations[static_cast<int>(rows.ColumnInt(3))];
    ++crops_of_pair[rows.ColumnInt(12)];
    side1.push_back(static_cast<double>(rows.ColumnInt(4)));
    if (!rows.ColumnIsNull(5) && !rows.ColumnIsNull(6)) {
      ++extracted;
      const bool reversed = rows.ColumnInt(15) != 0;
      const std::string root = dataset.root + "/";
      auto v = [&](int column) { return static_cast<int>(rows.ColumnInt(column)); };
      samples.push_back({rows.ColumnText(0),
                         rows.ColumnText(5),
                         rows.ColumnText(6),
                         rows.ColumnDouble(1),
                         rows.ColumnIsNull(2) ? -1.0 : rows.ColumnDouble(2),
                         static_cast<int>(rows.ColumnInt(3)),
                         rows.ColumnDouble(9),
                         rows.ColumnDouble(10),
                         rows.ColumnDouble(11),
                         root + rows.ColumnText(reversed ? 14 : 13),
                         root + rows.ColumnText(reversed ? 13 : 14),
                         {v(16), v(17), v(18), v(19)},
                         {v(20), v(21), v(22), v(23)}});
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
  crops["projected_precision"] = quantiles(projected);
  crops["projected_precision_below_half"] =
      projected.empty() ? 0.0
                        : static_cast<double>(std::count_if(projected.begin(), projected.end(),
                                                            [](double x) { return x < 0.5; })) /
                              projected.size();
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
  // Crops per pair that went through the crop stage (0 for the skipped ones).
  {
    int64_t most = 0;
    for (const auto& [pair, n] : crops_of_pair) most = std::max(most, n);
    std::vector<int64_t> per_pair(static_cast<size_t>(most) + 1, 0);
    for (const auto& [pair, n] : crops_of_pair) ++per_pair[static_cast<size_t>(n)];
    int64_t skipped_pairs = 0;
    for (const auto& [reason, n] : skipped.items()) skipped_pairs += n.get<int64_t>();
    per_pair[0] += skipped_pairs;
    crops["crops_per_pair_histogram"] = per_pair;
  }
  // The gallery by score: the extracted crops sorted by their pair's score, one taken from each
  // equal share of that order (deciles when 10 are shown), best first.
  std::stable_sort(samples.begin(), samples.end(),
                   [](const Sample& a, const Sample& b) { return a.score > b.score; });
  nlohmann::json shown = nlohmann::json::array();
  const size_t count = std::min<size_t>(samples.size(), static_cast<size_t>(gallery));
  for (size_t k = 0; k < count; ++k) {
    const size_t rank = (2 * k + 1) * samples.size() / (2 * count);
    const Sample& sample = samples[rank];
    shown.push_back({{"scene", sample.scene},
                     {"path1", sample.path1},
                     {"path2", sample.path2},
                     {"quality", sample.quality},
                     {"true_share", sample.true_share},
                     {"rotation", sample.rotation},
                     {"iou", sample.iou},
                     {"angle_deg", sample.angle_deg},
                     {"score", sample.score},
                     // The share of the crops that score at least as high (the best is in the
                     // top 1/n, never the "top 0 %").
                     {"score_rank", static_cast<double>(rank + 1) / samples.size()},
                     {"frame1", sample.frame1},
                     {"frame2", sample.frame2},
                     {"box1", sample.box1},
                     {"box2", sample.box2}});
  }
  crops["gallery"] = shown;
  return crops;
}

// A frame downscaled to `width` pixels with a crop's box drawn, as an embedded JPEG, or a note
// when the frame cannot be read.
std::string FrameWithBox(const std::string& path, const std::array<int, 4>& box, int width) {
  try {
    ReadImageHeader(path);  // size bounds from the header before anything is decoded
  } catch (const DataError& error) {
    return "<span class='missing'>unreadable: " + Escape(error.what()) + "</span>";
  }
  const cv::Mat frame = cv::imread(path, cv::IMREAD_COLOR | cv::IMREAD_IGNORE_ORIENTATION);
  if (frame.empty()) return "<span class='missing'>unreadable: " + Escape(path) + "</span>";
  const double scale = static_cast<double>(width) / frame.cols;
  cv::Mat small;
  cv::resize(frame, small, cv::Size(width, std::max(1, static_cast<int>(frame.rows * scale))), 0, 0,
             cv::INTER_AREA);
  cv::rectangle(
      small, cv::Point(static_cast<int>(box[0] * scale), static_cast<int>(box[1] * scale)),
      cv::Point(static_cast<int>(box[2] * scale) - 1, static_cast<int>(box[3] * scale) - 1),
      cv::Scalar(0, 200, 255), 2);
  std::vector<uchar> bytes;
  cv::imencode(".jpg", small, bytes, {cv::IMWRITE_JPEG_QUALITY, 80});
  return "<img width='" + std::to_string(small.cols) + "' height='" + std::to_string(small.rows) +
         "' alt='" + Escape(path) + "' src='data:image/jpeg;base64," +
         Base64(std::string(bytes.begin(), bytes.end())) + "'>";
}

std::string GalleryHtml(const nlohmann::json& gallery) {
  std::ostringstream html;
  html << "<div class='gallery'>";
  // A gallery number; NaN where the catalogue held none (a non-finite value is written as null).
  auto num = [](const nlohmann::json& g, const char* key) {
    return g.contains(key) && g[key].is_number() ? g[key].get<double>() : std::nan("");
  };
  for (const auto& g : gallery) {
    html << "<figure><div class='frames'>"
         << FrameWithBox(g["frame1"], g["box1"].get<std::array<int, 4>>(), 200)
         << FrameWithBox(g["frame2"], g["box2"].get<std::array<int, 4>>(), 200) << "</div>";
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
    char caption[320];
    std::snprintf(
        caption, sizeof(caption),
        "score %.3f (top %.0f %%): IoU %.2f, angle %.1f&deg;; crop fit %.2f%s, "
        "rotation %d&deg;",
        num(g, "score"), std::ceil(100 * num(g, "score_rank")), num(g, "iou"), num(g, "angle_deg"),
        num(g, "quality"),
        num(g, "true_share") >= 0
            ? (", true share " + std::to_string(num(g, "true_share")).substr(0, 4)).c_str()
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
  if (evaluation_gallery < 0)
    return "--evaluation-gallery must be >= 0, got " + std::to_string(evaluation_gallery);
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
    // The effective configuration of each stage over this dataset's units (usually one each).
    nlohmann::json configuration = nlohmann::json::object();
    {
      Statement configs = catalogue->db().Prepare(
          "SELECT stage, config, COUNT(*) FROM stage_runs WHERE status = 'done' AND substr(unit, "
          "1, length(?1) + 1) = ?1 || '/' GROUP BY stage, config ORDER BY MIN(run_id)");
      configs.Bind(1, dataset.name);
      while (configs.Step()) {
        nlohmann::json config = nlohmann::json::parse(configs.ColumnText(1), nullptr, false);
        configuration[configs.ColumnText(0)].push_back(
            {{"units", configs.ColumnInt(2)},
             {"config", config.is_discarded() ? nlohmann::json(configs.ColumnText(1)) : config}});
      }
    }
    auto setting = [&](const char* stage, const char* key) -> std::optional<double> {
      if (!configuration.contains(stage)) return std::nullopt;
      const nlohmann::json& config = configuration[stage][0]["config"];
      if (!config.is_object() || !config.contains(key) || !config[key].is_number())
        return std::nullopt;
      return config[key].get<double>();
    };
    const std::optional<double> min_score = setting("select", "min_score");
    double max_angle = 10;
    {
      Statement most = catalogue->db().Prepare(
          "SELECT MAX(angle_deg) FROM pairs p JOIN scenes s USING (scene_id) WHERE s.dataset_id = "
          "?1 AND angle_deg <= 180");  // an angle between optical axes; inf or 1e300 is damage
      most.Bind(1, dataset.dataset_id);
      if (most.Step() && !most.ColumnIsNull(0)) max_angle = std::max(10.0, most.ColumnDouble(0));
    }
    max_angle = std::ceil(max_angle / 10) * 10;
    Histogram iou(0, 1, options.bins), angle(0, max_angle, static_cast<int>(max_angle / 5)),
        score(0, 1, options.bins);
    std::vector<std::array<double, 3>> points;  // iou, angle, selected
    int64_t above_threshold = 0;
    nlohmann::json scenes = nlohmann::json::array();
    int64_t images_total = 0, candidates_total = 0, selected_total = 0, failed = 0;
    int64_t not_finite = 0;  // pairs with an IoU, angle or score that is inf or NaN
    std::map<std::string, int64_t> frames_dropped;
    int64_t frames_listed = 0;
    std::map<std::string, int64_t> failed_at;
    // xvc-sfm's photos per scene folder (its sub-models share one account): given, unregistered.
    std::map<std::string, std::pair<int64_t, std::vector<std::string>>> sfm_photos;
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
        if (!std::isfinite(pairs.ColumnDouble(0)) || !std::isfinite(pairs.ColumnDouble(1)) ||
            !std::isfinite(pairs.ColumnDouble(2))) {
          ++not_finite;  // counted as a candidate, left out of the plots
          ++num_candidates;
          num_selected += selected;
          continue;
        }
        iou.Add(pairs.ColumnDouble(0), selected);
        angle.Add(pairs.ColumnDouble(1), selected);
        score.Add(pairs.ColumnDouble(2), selected);
        points.push_back({pairs.ColumnDouble(0), pairs.ColumnDouble(1), selected ? 1.0 : 0.0});
        if (!min_score || pairs.ColumnDouble(2) > *min_score) ++above_threshold;
        ++num_candidates;
        num_selected += selected;
      }
      nlohmann::json info = nlohmann::json::parse(scene.info, nullptr, false);
      if (!info.is_discarded() && info.contains("sfm") && info["sfm"].is_object() &&
          info["sfm"].value("photos", nlohmann::json()).is_number_unsigned() &&
          info["sfm"].value("unregistered", nlohmann::json()).is_array()) {
        auto& [photos, unregistered] = sfm_photos[scene.name.substr(0, scene.name.find('/'))];
        photos = info["sfm"]["photos"].get<int64_t>();
        unregistered.clear();
        for (const auto& name : info["sfm"]["unregistered"])
          if (name.is_string()) unregistered.push_back(name.get<std::string>());
      }
      if (!info.is_discarded() && info.contains("frames_listed")) {
        frames_listed += info.value("frames_listed", 0);
        for (const char* key :
             {"frames_without_pose", "frames_without_intrinsics", "frames_subsampled_away"})
          frames_dropped[key] += info.value(key, 0);
      } else {
        frames_listed += num_images;
      }
      if (scene.status != "ok") ++failed_at[scene.failed_stage];
      Statement crops = catalogue->db().Prepare(
          "SELECT COUNT(*) FROM crops c JOIN pairs p USING (pair_id) WHERE p.scene_id = ?1");
      crops.Bind(1, scene.scene_id);
      const int64_t num_crops = crops.Step() ? crops.ColumnInt(0) : 0;
      scenes.push_back({{"name", scene.name},
                        {"status", scene.status},
                        {"failed_stage", scene.failed_stage},
                        {"failure_reason", scene.failure_reason},
                        {"images", num_images},
                        {"candidate_pairs", num_candidates},
                        {"selected_pairs", num_selected},
                        {"crop_pairs", num_crops},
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
    // At most 3000 points in the scatter: every selected pair, candidates evenly thinned.
    nlohmann::json scatter = nlohmann::json::array();
    {
      const size_t stride = std::max<size_t>(1, points.size() / 3000 + 1);
      for (size_t k = 0; k < points.size(); ++k)
        if (points[k][2] > 0 || k % stride == 0)
          scatter.push_back({points[k][0], points[k][1], points[k][2] > 0});
    }
    // Visible points per image.
    std::vector<double> visible;
    {
      Statement v = catalogue->db().Prepare(
          "SELECT v.num_visible FROM visibility v JOIN images i USING (image_id) JOIN scenes s ON "
          "s.scene_id = i.scene_id WHERE s.dataset_id = ?1");
      v.Bind(1, dataset.dataset_id);
      while (v.Step()) visible.push_back(static_cast<double>(v.ColumnInt(0)));
    }
    double max_visible = 1;
    for (const double n : visible) max_visible = std::max(max_visible, n);
    const nlohmann::json crop_stats =
        CropStatistics(catalogue, dataset, options.bins, options.gallery);
    // The funnel: how many make it through each step, and why the others did not.
    nlohmann::json funnel = nlohmann::json::array();
    auto step = [&](const std::string& name, int64_t count, nlohmann::json dropped) {
      funnel.push_back({{"step", name}, {"count", count}, {"dropped", std::move(dropped)}});
    };
    nlohmann::json frame_drops = nlohmann::json::object();
    const std::map<std::string, std::string> frame_words = {
        {"frames_without_pose", "frames without a pose"},
        {"frames_without_intrinsics", "frames without intrinsics"},
        {"frames_subsampled_away", "frames subsampled away (--stride or --subsampling)"}};
    for (const auto& [why, n] : frames_dropped)
      if (n > 0) frame_drops[frame_words.count(why) ? frame_words.at(why) : why] = n;
    for (const auto& [stage, n] : failed_at)
      frame_drops["scenes failed at " + (stage.empty() ? std::string("?") : stage)] = n;
    nlohmann::json unregistered_photos = nlohmann::json::array();
    if (!sfm_photos.empty()) {
      int64_t given = 0, unregistered = 0;
      for (const auto& [folder, account] : sfm_photos) {
        given += account.first;
        unregistered += static_cast<int64_t>(account.second.size());
        for (const std::string& name : account.second)
          unregistered_photos.push_back(folder + "/images/" + name);
      }
      step("photos given to COLMAP (xvc-sfm)", given,
           unregistered > 0 ? nlohmann::json{{"not registered in any COLMAP model, so not mined "
                                              "(listed below the table)",
                                              unregistered}}
                            : nlohmann::json::object());
    }
    step("images listed", frames_listed, nlohmann::json::object());
    step("images posed and kept", images_total, frame_drops);
    step("candidate pairs", candidates_total,
         {{"IoU below the overlap stage's --min-iou, not stored", nullptr}});
    if (min_score)
      step(
          "above the score threshold (" + Number(*min_score) + ")", above_threshold,
          {{"score IoU · 4cos α (1 − cos α) at or below the select stage's --min-score: too little "
            "overlap, or a viewpoint change too small or too large (the score peaks at α = 60°)",
            candidates_total - above_threshold}});
    step("selected", selected_total,
         {{"not chosen by the diverse selection: each selected pair takes its two images out, and "
           "every image with IoU above --suppress-iou to either, so a scene keeps about one pair "
           "per group of overlapping images",
           (min_score ? above_threshold : candidates_total) - selected_total}});
    if (!crop_stats.is_null()) {
      step("selected pairs with crops", crop_stats["pairs_with_crops"].get<int64_t>(),
           crop_stats["pairs_skipped"]);
      step("crop pairs", crop_stats["crops"].get<int64_t>(), nlohmann::json::object());
      step("extracted", crop_stats["extracted"].get<int64_t>(),
           crop_stats["crops"].get<int64_t>() > crop_stats["extracted"].get<int64_t>()
               ? nlohmann::json{{"not extracted yet", crop_stats["crops"].get<int64_t>() -
                                                          crop_stats["extracted"].get<int64_t>()}}
               : nlohmann::json::object());
    }
    nlohmann::json manifest;  // null: imported crops, or ingested by an older xvc
    {
      Statement stored = catalogue->db().Prepare("SELECT value FROM meta WHERE key = ?1");
      stored.Bind(1, "manifest:" + dataset.name);
      if (stored.Step()) {
        manifest = nlohmann::json::parse(stored.ColumnText(0), nullptr, false);
        if (manifest.is_discarded()) manifest = nullptr;
      }
    }
    datasets.push_back(
        {{"name", dataset.name},
         {"manifest", manifest},
         {"kind", dataset.kind},
         {"funnel", funnel},
         {"unregistered_photos", unregistered_photos},
         {"configuration", configuration},
         {"thresholds",
          {{"min_iou", setting("overlap", "min_iou")
                           ? nlohmann::json(*setting("overlap", "min_iou"))
                           : nlohmann::json()},
           {"min_score", min_score ? nlohmann::json(*min_score) : nlohmann::json()}}},
         {"scatter", scatter},
         {"visible_points",
          {{"lo", 0}, {"hi", max_visible}, {"counts", Bin(visible, 0, max_visible, options.bins)}}},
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
         {"pairs_not_finite", not_finite},
         {"crops", crop_stats}});
  }
  report["datasets"] = datasets;
  nlohmann::json training = nlohmann::json::array();
  for (const std::string& run : options.train_runs) {
    const std::string csv = (std::filesystem::path(run) / "losses.csv").string();
    if (!std::filesystem::is_regular_file(csv))
      throw DataError(csv, "", "no losses.csv: not an xvc-train run folder (--train-run)");
    std::istringstream lines(ReadFileToString(csv));
    std::string header;
    std::getline(lines, header);
    if (header.rfind("step,loss", 0) != 0)
      throw DataError(csv, "line 1", "expected the header step,loss,...; got '" + header + "'");
    std::vector<double> steps, losses;
    int line_number = 1;
    for (std::string line; std::getline(lines, line);) {
      ++line_number;
      if (line.empty()) continue;
      double step = 0, loss = 0;
      if (std::sscanf(line.c_str(), "%lf,%lf", &step, &loss) != 2 || !std::isfinite(loss))
        throw DataError(csv, "line " + std::to_string(line_number), "not step,loss numbers");
      steps.push_back(step);
      losses.push_back(loss);
    }
    const std::string figure = (std::filesystem::path(run) / "completion.png").string();
    // xvc-finetune's runs describe their model in run.json; xvc-train's pre-train.
    std::string loss_title = "Training loss (masked patches, normalised targets)";
    const std::string record = (std::filesystem::path(run) / "run.json").string();
    if (std::filesystem::is_regular_file(record)) {
      try {
        const nlohmann::json model = nlohmann::json::parse(ReadFileToString(record)).at("model");
        loss_title = "Fine-tuning loss (" + model.value("loss", std::string("?")) + ", " +
                     model.value("task", std::string("?")) + ")";
      } catch (const std::exception&) {
      }
    }
    training.push_back(
        {{"run", run},
         {"loss_title", loss_title},
         {"steps", steps},
         {"losses", losses},
         {"completion",
          std::filesystem::is_regular_file(figure) ? nlohmann::json(figure) : nlohmann::json()}});
  }
  report["training"] = training;
  nlohmann::json evaluations = nlohmann::json::array();
  for (const std::string& folder : options.evaluations)
    evaluations.push_back(ReadEvaluation(folder, options.evaluation_gallery));
  report["evaluations"] = evaluations;
  // Stage runs: every (stage, unit) row is its latest run; the time is the sum of the units' own
  // times (started to finished), so reruns of other units do not stretch it. A span shared by
  // several units (one COLMAP run for a scene's sub-models) counts once.
  nlohmann::json stages = nlohmann::json::array();
  Statement runs = catalogue->db().Prepare(
      "SELECT stage, status, COUNT(*), MIN(started), MAX(finished), group_concat(DISTINCT "
      "started || ' ' || finished) FROM stage_runs GROUP BY stage, status ORDER BY MIN(run_id), "
      "status");
  while (runs.Step()) {
    double unit_seconds = 0;
    std::istringstream spans(runs.ColumnText(5));
    for (std::string span; std::getline(spans, span, ',');) {
      const size_t space = span.find(' ');
      if (space == std::string::npos) continue;
      const double a = IsoSeconds(span.substr(0, space)), b = IsoSeconds(span.substr(space + 1));
      if (a > 0 && b >= a) unit_seconds += b - a;
    }
    // What each stage produces, for its throughput.
    static const std::map<std::string, std::pair<std::string, std::string>> kItems = {
        {"ingest", {"images", "SELECT COUNT(*) FROM images"}},
        {"visibility", {"visible sets", "SELECT COUNT(*) FROM visibility"}},
        {"overlap", {"candidate pairs", "SELECT COUNT(*) FROM pairs"}},
        {"select", {"selected pairs", "SELECT COUNT(*) FROM pairs WHERE selected = 1"}},
        {"crops", {"crop pairs", "SELECT COUNT(*) FROM crops"}},
        {"extract",
         {"extracted crop pairs", "SELECT COUNT(*) FROM crops WHERE path1 IS NOT NULL"}}};
    nlohmann::json items = nullptr;
    if (const auto it = kItems.find(runs.ColumnText(0));
        it != kItems.end() && runs.ColumnText(1) == "done") {
      Statement count = catalogue->db().Prepare(it->second.second);
      count.Step();
      items = {{"what", it->second.first}, {"count", count.ColumnInt(0)}};
    }
    stages.push_back({{"stage", runs.ColumnText(0)},
                      {"status", runs.ColumnText(1)},
                      {"units", runs.ColumnInt(2)},
                      {"unit_seconds", unit_seconds},
                      {"items", items},
                      {"first_started", runs.ColumnText(3)},
                      {"last_finished", runs.ColumnText(4)}});
  }
  report["stage_runs"] = stages;
  report["hardware_threads"] = std::max(1u, std::thread::hardware_concurrency());
  return report;
}

std::string RenderReportHtml(const nlohmann::json& report) {
  std::ostringstream html;
  html << "<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'><meta name='viewport' "
          "content='width=device-width, initial-scale=1'><title>xvc report</title><style>"
          "body{font-family:sans-serif;margin:1em auto;padding:0 1em;max-width:1200px;"
          "line-height:1.4}h2{border-bottom:1px solid #ccc;margin-top:1.6em}"
          "table{border-collapse:collapse;margin:.6em 0}.scroll{overflow-x:auto;max-width:100%;"
          // A shadow at an edge beyond which the table goes on: the hint that it scrolls (the
          // white covers ride with the content, the shadows stay with the box).
          "background:linear-gradient(to right,#fff 30%,rgba(255,255,255,0)),"
          "linear-gradient(to right,rgba(255,255,255,0),#fff 70%) 100% 0,"
          "radial-gradient(farthest-side at 0 50%,rgba(0,0,0,.3),rgba(0,0,0,0)),"
          "radial-gradient(farthest-side at 100% 50%,rgba(0,0,0,.3),rgba(0,0,0,0)) 100% 0;"
          "background-repeat:no-repeat;background-size:40px 100%,40px 100%,14px 100%,14px 100%;"
          "background-attachment:local,local,scroll,scroll}"
          "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}th{background:#eee}"
          "td.l,th.l{text-align:left}tr.failed td{background:#fde}"
          ".plots{display:flex;flex-wrap:wrap;gap:1em}.plot{width:460px;max-width:100%;"
          "height:auto;font-family:sans-serif}"
          ".gallery{display:flex;flex-wrap:wrap;gap:1em}figure{margin:0;max-width:100%}"
          "figure img{margin-right:2px;max-width:48%;height:auto}.frames img{max-width:49%}"
          "figcaption{font-size:11px;color:#555;max-width:330px}code,pre{white-space:pre-wrap;"
          "word-break:break-all}p.empty{color:#777;font-style:italic}"
          "details pre{font-size:11px;background:#f6f6f6;padding:.5em}</style></head><body>\n";
  html << "<h1>xvc pair-mining report</h1><p>Catalogue <code>" << Escape(report["catalogue"])
       << "</code>, generated " << Escape(report["generated"]) << " by xvc "
       << Escape(report["xvc_version"]) << ", schema version " << report["schema_version"]
       << ", last written by xvc " << Escape(report["catalogue_written_by"]) << ".</p>\n";
  html << "<h2>Datasets</h2><div class='scroll'><table><tr><th class='l'>dataset</th><th "
          "class='l'>kind</th><th>scenes</th><th>failed</th>"
          "<th>images</th><th>candidate pairs</th><th>selected pairs</th></tr>\n";
  for (const auto& d : report["datasets"]) {
    html << "<tr><td class='l'>" << Escape(d["name"]) << "</td><td class='l'>" << Escape(d["kind"])
         << "</td><td>" << d["num_scenes"] << "</td><td>" << d["failed_scenes"] << "</td><td>"
         << d["images"] << "</td><td>" << d["candidate_pairs"] << "</td><td>" << d["selected_pairs"]
         << "</td></tr>\n";
  }
  html << "</table></div>\n";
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
    html << "<h2>" << Escape(d["name"])
         << "</h2>\n<h3>Funnel</h3><div class='scroll'><table "
            "class='funnel'><tr><th class='l'>step</th><th>count</th><th class='l'>left out, "
            "and why</th></tr>\n";
    for (const auto& f : d["funnel"]) {
      std::string why;
      for (const auto& [reason, n] : f["dropped"].items())
        why += (why.empty() ? "" : "; ") + Escape(reason) +
               (n.is_null() ? std::string() : " &times;" + std::to_string(n.get<int64_t>()));
      html << "<tr><td class='l'>" << Escape(f["step"]) << "</td><td>" << f["count"]
           << "</td><td class='l'>" << why << "</td></tr>\n";
    }
    html << "</table></div>\n";
    if (d.contains("unregistered_photos") && !d["unregistered_photos"].empty()) {
      html << "<p>Photos COLMAP did not register (relative to the dataset root): ";
      size_t shown = 0;
      for (const auto& name : d["unregistered_photos"]) {
        if (shown == 50) {
          html << ", and " << d["unregistered_photos"].size() - shown << " more";
          break;
        }
        html << (shown++ == 0 ? "" : ", ") << "<code>" << Escape(name) << "</code>";
      }
      html << ".</p>\n";
    }
    auto histogram = [&](const char* key) {
      const auto& h = d["histograms"][key];
      return std::vector<Series>{
          {"candidates", "#bbb", h["candidates"].get<std::vector<int64_t>>()},
          {"selected", "#2a6fdb", h["selected"].get<std::vector<int64_t>>()}};
    };
    auto threshold = [&](const char* key) -> std::optional<double> {
      const auto& t = d["thresholds"][key];
      return t.is_null() ? std::nullopt : std::optional<double>(t.get<double>());
    };
    if (d["candidate_pairs"].get<int64_t>() == 0) {
      html << "<p class='empty'>No candidate pairs in this dataset (yet): the overlap stage has "
              "not run, or no two images overlap above its --min-iou.</p>\n";
    } else {
      html << "<h3>Pairs</h3><div class='plots'>"
           << BarChartSvg("IoU of the visible sets", "IoU", 0, 1, histogram("iou"),
                          threshold("min_iou"), "--min-iou")
           << BarChartSvg("Viewpoint angle", "angle between the optical axes (degrees)", 0,
                          d["histograms"]["angle_deg"]["hi"].get<double>(), histogram("angle_deg"))
           << BarChartSvg("Score IoU·4cos(α)(1−cos(α))", "score", 0, 1, histogram("score"),
                          threshold("min_score"), "--min-score")
           << ScatterSvg(d["scatter"]) << "</div>\n";
      if (d.value("pairs_not_finite", int64_t{0}) > 0)
        html << "<p class='note'>" << d["pairs_not_finite"].get<int64_t>()
             << " candidate pairs have an IoU, angle or score that is not a finite number (a "
                "damaged catalogue?): they are counted above but left out of these plots.</p>\n";
    }
    if (d["visible_points"]["hi"].get<double>() > 1)
      html << "<div class='plots'>"
           << BarChartSvg("Visible points per image",
                          "visible points (mesh vertices, SfM points "
                          "or samples)",
                          0, d["visible_points"]["hi"].get<double>(),
                          {{"images", "#6a994e",
                            d["visible_points"]["counts"].get<std::vector<int64_t>>()}},
                          std::nullopt, "", "images")
           << "</div>\n";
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
           << " extracted";
      // Where: xvc-extract's --out as its run recorded it (relative to the catalogue's folder).
      const nlohmann::json extract = d["configuration"].value("extract", nlohmann::json::array());
      if (extract.is_array() && !extract.empty() && extract[0].is_object()) {
        const nlohmann::json config = extract[0].value("config", nlohmann::json());
        if (config.is_object() && config.value("out", nlohmann::json()).is_string()) {
          const std::filesystem::path out = config["out"].get<std::string>();
          const std::filesystem::path folder =
              std::filesystem::path(report["catalogue"].get<std::string>()).parent_path();
          html << " to <code>"
               << Escape(out.is_absolute() ? out.string()
                                           : (folder / out).lexically_normal().string())
               << "</code> (naver/croco's layout, with <code>listing.txt</code>)";
        }
      }
      html << ".";
      if (!c["rotations"].empty()) {
        std::string rotations;
        for (const auto& [rotation, count] : c["rotations"].items())
          rotations += (rotations.empty() ? "" : ", ") + Escape(rotation) + "&deg; &times;" +
                       std::to_string(count.get<int64_t>());
        html << " Quarter turns of crop 2: " << rotations << ".";
      }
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
      if (!c["projected_precision"].is_null()) {
        char line[512];
        std::snprintf(
            line, sizeof(line),
            "<p>The same held-out points projected into image 2 by the model (co-visible or not: "
            "a denser judge on large photos, where a crop holds few co-visible tracks): min %.3f, "
            "10th percentile %.3f, median %.3f; %.1f %% of crops below 0.5.</p>",
            c["projected_precision"]["min"].get<double>(),
            c["projected_precision"]["p10"].get<double>(),
            c["projected_precision"]["median"].get<double>(),
            100 * c["projected_precision_below_half"].get<double>());
        html << line;
      }
      if (c.contains("shared_tracks")) {
        char line[512];
        // A median of no values is "none", not 0.
        auto median = [&](const char* key, const char* format) {
          if (c[key].is_null()) return std::string("none");
          char text[32];
          std::snprintf(text, sizeof(text), format, c[key]["median"].get<double>());
          return std::string(text);
        };
        std::snprintf(line, sizeof(line),
                      "<p>SfM tracks shared by the pairs' images: median %s; %d pairs share fewer "
                      "than 30 (their median overlap IoU %s, against %s for the others). "
                      "<code>xvc-select --min-shared-tracks N</code> keeps such pairs out of the "
                      "selection.</p>",
                      median("shared_tracks", "%.0f").c_str(),
                      c["pairs_under_30_tracks"].get<int>(),
                      median("iou_under_30_tracks", "%.2f").c_str(),
                      median("iou_30_tracks_or_more", "%.2f").c_str());
        html << line;
      }
      auto one = [](const char* name, const nlohmann::json& counts) {
        return std::vector<Series>{{name, "#2a6fdb", counts.get<std::vector<int64_t>>()}};
      };
      const auto& per_pair = c["crops_per_pair_histogram"];
      if (c["crops"].get<int64_t>() > 0) {
        html << "<div class='plots'>"
             << BarChartSvg("Crop pairs per pair cut", "crop pairs of the pair", 0,
                            static_cast<double>(per_pair.size()), one("pairs", per_pair),
                            std::nullopt, "", "pairs", /*integer_bins=*/true)
             << BarChartSvg("Crop fit inlier share", "share of the pair's correspondences", 0, 1,
                            one("crop pairs", c["quality_histogram"]), std::nullopt, "",
                            "crop pairs")
             << (c["true_share"].is_null()
                     ? std::string()
                     : BarChartSvg("True share (ground truth)", "share of crop 1 seen in crop 2", 0,
                                   1, one("crop pairs", c["true_share_histogram"]), std::nullopt,
                                   "", "crop pairs"))
             << (c["track_precision"].is_null()
                     ? std::string()
                     : BarChartSvg("Precision on held-out SfM tracks", "precision", 0, 1,
                                   one("crop pairs", c["track_precision_histogram"]), std::nullopt,
                                   "", "crop pairs"))
             << "</div>\n";
      }
      if (!c["gallery"].empty()) {
        html
            << "<h3>Gallery by score</h3><p>Extracted crop pairs, one from each equal share of the "
               "pairs ordered by score (best first): the pair's two frames with the crop's box "
               "drawn, then the two extracted crops.</p>"
            << GalleryHtml(c["gallery"]);
      }
    }
    // The frame columns only where the reader counts frames (ARKitScenes' trajectories).
    bool frames = false;
    for (const auto& s : d["scenes"]) frames = frames || s["ingest"].contains("frames_listed");
    html << "<h3>Scenes</h3><div class='scroll'><table><tr><th class='l'>scene</th><th "
            "class='l'>status</th><th>images</th><th>candidates</th><th>selected</th>"
            "<th>crop pairs</th>"
         << (frames ? "<th>frames listed</th><th>without pose</th>" : "")
         << "<th class='l'>failure</th></tr>\n";
    for (const auto& s : d["scenes"]) {
      const bool failed = s["status"] != "ok";
      html << "<tr" << (failed ? " class='failed'" : "") << "><td class='l'>" << Escape(s["name"])
           << "</td><td class='l'>" << Escape(s["status"]) << "</td><td>" << s["images"]
           << "</td><td>" << s["candidate_pairs"] << "</td><td>" << s["selected_pairs"]
           << "</td><td>" << s.value("crop_pairs", int64_t{0}) << "</td>";
      if (frames)
        html << "<td>" << s["ingest"].value("frames_listed", 0) << "</td><td>"
             << s["ingest"].value("frames_without_pose", 0) << "</td>";
      html << "<td class='l'>"
           << (failed ? Escape(s["failed_stage"].get<std::string>() + ": " +
                               s["failure_reason"].get<std::string>())
                      : "")
           << "</td></tr>\n";
    }
    html << "</table></div>\n";
  }
  if (!report["training"].empty()) {
    html << "<h2>Training</h2>\n";
    for (const auto& t : report["training"]) {
      const std::vector<double> losses = t["losses"];
      html << "<h3>" << Escape(t["run"]) << "</h3>";
      if (losses.empty()) {
        html << "<p class='empty'>No step logged yet.</p>";
        continue;
      }
      char summary[160];
      std::snprintf(summary, sizeof(summary),
                    "<p>%zu logged steps; loss %.4f at the first, %.4f "
                    "at the last.</p>",
                    losses.size(), losses.front(), losses.back());
      html << summary << "<div class='plots'>"
           << LossChartSvg(t["steps"], losses, t.value("loss_title", std::string("Training loss")))
           << "</div>";
      if (!t["completion"].is_null()) {
        std::string bytes;
        try {
          bytes = ReadFileToString(t["completion"].get<std::string>());
        } catch (const std::exception&) {
        }
        // The column names in a grid of the image's own four equal columns and width, so that
        // each stands over its column at any page width.
        html << "<figure class='completion'><div class='cols' style='display:grid;"
                "grid-template-columns:repeat(4,1fr);max-width:896px;font-size:12px;"
                "font-weight:bold;text-align:center'><div>image 2 (reference)</div><div>image 1, "
                "90 % masked</div><div>completion</div><div>image 1</div></div>"
                "<img style='width:100%;max-width:896px;display:block' alt='completion' "
                "src='data:image/png;base64,"
             << Base64(bytes)
             << "'><figcaption>Two samples of the last batch, one per row, in the columns "
                "named above.</figcaption></figure>\n";
      }
    }
  }
  if (report.contains("evaluations") && !report["evaluations"].empty()) {
    html << "<h2>Stereo and flow evaluation</h2>\n";
    for (const auto& evaluation : report["evaluations"]) html << EvaluationHtml(evaluation);
  }
  html << "<h2>Stage runs</h2><p>The latest run of every unit; time is the sum of the units' own "
          "times (the machine has "
       << report["hardware_threads"]
       << " hardware threads).</p><div class='scroll'><table><tr><th class='l'>stage</th><th "
          "class='l'>status</th><th>units</th><th>unit time (s)</th><th>units/s</th><th "
          "class='l'>throughput (per second, and per hardware thread)</th><th class='l'>first "
          "started</th><th class='l'>last finished</th></tr>\n";
  for (const auto& r : report["stage_runs"]) {
    const double seconds = r["unit_seconds"].get<double>();
    char timing[96];
    std::snprintf(timing, sizeof(timing), "%.1f</td><td>%s", seconds,
                  seconds > 0 ? Number(r["units"].get<double>() / seconds).c_str() : "");
    std::string throughput;
    if (!r["items"].is_null() && seconds > 0) {
      const double rate = r["items"]["count"].get<double>() / seconds;
      const double per_thread = rate / report["hardware_threads"].get<double>();
      throughput = std::to_string(r["items"]["count"].get<int64_t>()) + " " +
                   r["items"]["what"].get<std::string>() + ": " + Tick(rate, rate) + "/s, " +
                   Tick(per_thread, per_thread) + "/s per thread";
    }
    html << "<tr><td class='l'>" << Escape(r["stage"]) << "</td><td class='l'>"
         << Escape(r["status"]) << "</td><td>" << r["units"] << "</td><td>" << timing
         << "</td><td class='l'>" << Escape(throughput) << "</td><td class='l'>"
         << Escape(r["first_started"]) << "</td><td class='l'>" << Escape(r["last_finished"])
         << "</td></tr>\n";
  }
  html << "</table></div>\n<h2>Provenance</h2><p>Report by xvc " << Escape(report["xvc_version"])
       << "; the manifest each dataset was ingested from and the effective configuration of "
          "each stage, as recorded with its runs:</p>\n";
  for (const auto& d : report["datasets"]) {
    if (d["manifest"].is_object()) {
      html << "<details><summary>" << Escape(d["name"]) << ": manifest "
           << Escape(d["manifest"]["path"]) << "</summary><pre>" << Escape(d["manifest"]["text"])
           << "</pre></details>\n";
    } else {
      html << "<p>" << Escape(d["name"])
           << ": no manifest recorded (imported crops, or ingested by an older xvc).</p>\n";
    }
    for (const auto& [stage, configs] : d["configuration"].items()) {
      for (const auto& c : configs)
        html << "<details><summary>" << Escape(d["name"]) << ": " << Escape(stage) << " ("
             << c["units"] << " units)</summary><pre>" << Escape(c["config"].dump(1))
             << "</pre></details>\n";
    }
  }
  html << "<p>Figures as JSON beside this page.</p></body></html>\n";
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
