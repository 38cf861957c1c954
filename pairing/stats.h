#pragma once
// Small statistics used by tests and reports.

#include <vector>

namespace xvc {

// Spearman's rank correlation (Pearson on average ranks, ties averaged). 0 for fewer than 2 values
// or a constant input.
double SpearmanCorrelation(const std::vector<double>& a, const std::vector<double>& b);

// Average ranks (1-based), ties share the mean of their ranks.
std::vector<double> AverageRanks(const std::vector<double>& values);

}  // namespace xvc
