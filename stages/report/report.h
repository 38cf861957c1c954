#pragma once
// xvc-report: statistics of a catalogue, as a self-contained HTML page (inline SVG plots, no
// scripts or downloads) and the same figures as JSON.
//
// Per dataset and scene: images, candidate and selected pairs, status and failure reason;
// histograms of IoU, viewpoint angle and score, for candidates and for selected pairs; crops: pairs
// with crops and skipped by reason, rotations, fit quality, ground-truth share where known, and a
// gallery of extracted crop pairs side by side (the paper's Figure 3).

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "stages/catalogue/catalogue.h"

namespace xvc {

struct ReportOptions {
  std::string html_path;  // the page; the JSON goes beside it with the extension .json
  int bins = 20;          // histogram bins for IoU and score; the angle uses 5-degree bins to 180
  int gallery = 12;       // extracted crop pairs shown per dataset (embedded in the page)
  // xvc-train run folders to show (loss curve from losses.csv, completion.png when present).
  std::vector<std::string> train_runs;
  // xvc-evaluate output folders to show (figures per benchmark, a gallery of predictions).
  std::vector<std::string> evaluations;
  int evaluation_gallery = 4;  // pairs drawn per evaluation

  std::string Check() const;
};

nlohmann::json BuildReport(Catalogue* catalogue, const ReportOptions& options);
std::string RenderReportHtml(const nlohmann::json& report);
// Builds and writes both files atomically; returns the JSON path.
std::string WriteReport(Catalogue* catalogue, const ReportOptions& options);

}  // namespace xvc
