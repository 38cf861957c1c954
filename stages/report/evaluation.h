#pragma once
// The report's stereo and flow section: what xvc-evaluate wrote into a folder (metrics.json, one
// prediction and scale map per pair), as figures per benchmark and a gallery of the first pairs:
// left image, ground truth, prediction, error map and predicted scale, each a false-colour PNG
// embedded in the page.

#include <nlohmann/json.hpp>
#include <string>

namespace xvc {

// The section's JSON for one xvc-evaluate --out folder: benchmark, task, model, tiling, counts,
// overall figures, per-pair figures, and the files of the first `gallery` evaluated pairs. Throws
// DataError naming the folder's metrics.json when it is missing or not xvc-evaluate's.
nlohmann::json ReadEvaluation(const std::string& folder, int gallery);

// The HTML of one evaluation (its gallery images rendered from the files the JSON names).
std::string EvaluationHtml(const nlohmann::json& evaluation);

}  // namespace xvc
