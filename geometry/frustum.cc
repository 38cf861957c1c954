#include "geometry/frustum.h"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <tuple>
#include <unordered_map>

namespace xvc {
namespace {

// A uniform grid over the frustums' bounding boxes: per occupied cell, the frustums whose box
// meets it. Cell indices are relative to the scene's lower corner.
class FrustumGrid {
 public:
  struct Cell {
    Eigen::Vector3i index;
    std::vector<uint32_t> frustums;  // increasing
  };

  FrustumGrid(const std::vector<Frustum>& frustums, double cell) : cell_(cell) {
    Eigen::AlignedBox3d scene;
    for (const Frustum& f : frustums) scene.extend(f.Box());
    origin_ = scene.min();
    const Eigen::Vector3d extent = scene.sizes() / cell;
    if (!(extent.maxCoeff() < (1 << 20)))
      throw std::runtime_error("frustum grid: the scene spans " +
                               std::to_string(scene.sizes().maxCoeff()) +
                               " units, over 2^20 cells of far/4 = " + std::to_string(cell) +
                               "; is far_m in the model's units?");
    std::unordered_map<uint64_t, uint32_t> slot;
    for (size_t f = 0; f < frustums.size(); ++f) {
      const Eigen::Vector3i lo = Index(frustums[f].Box().min()),
                            hi = Index(frustums[f].Box().max());
      for (int x = lo.x(); x <= hi.x(); ++x)
        for (int y = lo.y(); y <= hi.y(); ++y)
          for (int z = lo.z(); z <= hi.z(); ++z) {
            const auto [it, inserted] = slot.emplace(Key(x, y, z), cells_.size());
            if (inserted) cells_.push_back({Eigen::Vector3i(x, y, z), {}});
            cells_[it->second].frustums.push_back(static_cast<uint32_t>(f));
          }
    }
    // A fixed cell order (by index), so that sample ids do not depend on hashing.
    std::sort(cells_.begin(), cells_.end(), [](const Cell& a, const Cell& b) {
      return std::tie(a.index.z(), a.index.y(), a.index.x()) <
             std::tie(b.index.z(), b.index.y(), b.index.x());
    });
  }
  // A cell's unique 64-bit key (indices are below 2^20, checked in the constructor).
  static uint64_t Key(int x, int y, int z) {
    return (uint64_t(uint32_t(x)) << 42) | (uint64_t(uint32_t(y)) << 21) | uint32_t(z);
  }
  static uint64_t Key(const Cell& c) { return Key(c.index.x(), c.index.y(), c.index.z()); }
  const std::vector<Cell>& Cells() const { return cells_; }
  Eigen::Vector3d CellMin(const Cell& c) const { return origin_ + c.index.cast<double>() * cell_; }
  double CellSize() const { return cell_; }

 private:
  Eigen::Vector3i Index(const Eigen::Vector3d& p) const {
    const Eigen::Vector3d r = (p - origin_) / cell_;
    return Eigen::Vector3i(static_cast<int>(std::floor(r.x())), static_cast<int>(std::floor(r.y())),
                           static_cast<int>(std::floor(r.z())));
  }
  double cell_;
  Eigen::Vector3d origin_;
  std::vector<Cell> cells_;
};

}  // namespace

std::string FrustumOptions::Check() const {
  if (!(far_m > 0)) return "far_m must be > 0, got " + std::to_string(far_m);
  if (!(samples_per_frustum >= 10))
    return "samples_per_frustum must be >= 10, got " + std::to_string(samples_per_frustum);
  return "";
}

Frustum::Frustum(const CameraView& view, double far) : far_(far) {
  const Eigen::Vector4d k = view.camera.PinholePart();  // fx fy cx cy
  x_lo_ = (0 - k[2]) / k[0];
  x_hi_ = (view.camera.width - k[2]) / k[0];
  y_lo_ = (0 - k[3]) / k[1];
  y_hi_ = (view.camera.height - k[3]) / k[1];
  cam_from_world_rotation_ = view.cam_from_world.RotationMatrix();
  cam_from_world_translation_ = view.cam_from_world.translation;
  apex_ = CameraCenterInWorld(view.cam_from_world);
  const Eigen::Matrix3d world_from_cam = cam_from_world_rotation_.transpose();
  box_.extend(apex_);
  for (double x : {x_lo_, x_hi_})
    for (double y : {y_lo_, y_hi_})
      box_.extend(apex_ + world_from_cam * (Eigen::Vector3d(x, y, 1.0) * far_));
}

bool Frustum::Contains(const Eigen::Vector3d& p) const {
  const Eigen::Vector3d q = cam_from_world_rotation_ * p + cam_from_world_translation_;
  if (!(q.z() > 0 && q.z() <= far_)) return false;
  const double x = q.x() / q.z(), y = q.y() / q.z();
  return x >= x_lo_ && x < x_hi_ && y >= y_lo_ && y < y_hi_;
}

double Frustum::Volume() const {
  return (x_hi_ - x_lo_) * (y_hi_ - y_lo_) * far_ * far_ * far_ / 3.0;
}

std::vector<std::vector<uint32_t>> FrustumSampleSets(const std::vector<CameraView>& views,
                                                     const FrustumOptions& options,
                                                     size_t* num_samples) {
  std::vector<Frustum> frustums;
  frustums.reserve(views.size());
  for (const CameraView& v : views) frustums.emplace_back(v, options.far_m);
  std::vector<std::vector<uint32_t>> sets(views.size());
  if (num_samples) *num_samples = 0;
  if (frustums.empty()) return sets;
  std::vector<double> volumes;
  for (const Frustum& f : frustums) volumes.push_back(f.Volume());
  std::nth_element(volumes.begin(), volumes.begin() + volumes.size() / 2, volumes.end());
  const double density = options.samples_per_frustum / volumes[volumes.size() / 2];
  // A Poisson process of this density over every cell that a frustum box meets, restricted to the
  // union of the frustums: uniform over the union, each point drawn once (cells partition space).
  // Cells of a quarter of the far distance keep each point's candidates close to the frustums that
  // contain it. Cells are independent (their own generator), so they run in parallel and the result
  // does not depend on the thread count.
  const FrustumGrid grid(frustums, options.far_m / 4);
  const std::vector<FrustumGrid::Cell>& cells = grid.Cells();
  const double cell = grid.CellSize();
  const double expected_per_cell = density * cell * cell * cell;
  // Per cell, for each kept point: the number of frustums containing it, then their indices.
  std::vector<std::vector<uint32_t>> members(cells.size());
  const int threads =
      options.num_threads > 0 ? options.num_threads : tbb::this_task_arena::max_concurrency();
  tbb::task_arena arena(threads);
  arena.execute([&] {
    tbb::parallel_for(
        tbb::blocked_range<size_t>(0, cells.size(), 16), [&](const tbb::blocked_range<size_t>& r) {
          std::vector<uint32_t> inside;
          for (size_t c = r.begin(); c != r.end(); ++c) {
            const FrustumGrid::Cell& cell_c = cells[c];
            std::mt19937_64 rng(options.seed * 0x9E3779B97F4A7C15ull ^ FrustumGrid::Key(cell_c));
            std::poisson_distribution<int64_t> count(expected_per_cell);
            std::uniform_real_distribution<double> uniform(0.0, 1.0);
            const Eigen::Vector3d lo = grid.CellMin(cell_c);
            const int64_t n = count(rng);
            std::vector<uint32_t>& out = members[c];
            for (int64_t s = 0; s < n; ++s) {
              const Eigen::Vector3d p =
                  lo + cell * Eigen::Vector3d(uniform(rng), uniform(rng), uniform(rng));
              inside.clear();
              for (uint32_t g : cell_c.frustums)
                if (frustums[g].Contains(p)) inside.push_back(g);
              if (inside.empty()) continue;
              out.push_back(static_cast<uint32_t>(inside.size()));
              out.insert(out.end(), inside.begin(), inside.end());
            }
          }
        });
  });
  uint32_t next = 0;
  for (std::vector<uint32_t>& list : members) {
    for (size_t k = 0; k < list.size();) {
      const uint32_t id = next++;
      const uint32_t m = list[k++];
      for (uint32_t e = 0; e < m; ++e) sets[list[k++]].push_back(id);
    }
    std::vector<uint32_t>().swap(list);
  }
  if (num_samples) *num_samples = next;
  return sets;  // ids grow monotonically, so each set is sorted
}

double FrustumIouMonteCarlo(const Frustum& a, const Frustum& b, int samples, uint64_t seed) {
  Eigen::AlignedBox3d box = a.Box();
  box.extend(b.Box());
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> uniform(0.0, 1.0);
  int64_t both = 0, either = 0;
  for (int s = 0; s < samples; ++s) {
    const Eigen::Vector3d p = box.min() + box.sizes().cwiseProduct(Eigen::Vector3d(
                                              uniform(rng), uniform(rng), uniform(rng)));
    const bool in_a = a.Contains(p), in_b = b.Contains(p);
    both += in_a && in_b;
    either += in_a || in_b;
  }
  return either > 0 ? static_cast<double>(both) / either : 0.0;
}

}  // namespace xvc
