#include "geometry/frustum.h"

#include <algorithm>
#include <cmath>
#include <unordered_map>

namespace xvc {
namespace {

// A uniform grid over frustum bounding boxes: the frustums whose box may contain a point.
class FrustumGrid {
 public:
  FrustumGrid(const std::vector<Frustum>& frustums, double cell) : cell_(cell) {
    for (size_t f = 0; f < frustums.size(); ++f) {
      const Eigen::Vector3i lo = Cell(frustums[f].Box().min()), hi = Cell(frustums[f].Box().max());
      for (int x = lo.x(); x <= hi.x(); ++x)
        for (int y = lo.y(); y <= hi.y(); ++y)
          for (int z = lo.z(); z <= hi.z(); ++z)
            cells_[Key(x, y, z)].push_back(static_cast<uint32_t>(f));
    }
  }
  const std::vector<uint32_t>& Candidates(const Eigen::Vector3d& p) const {
    static const std::vector<uint32_t> kNone;
    const Eigen::Vector3i c = Cell(p);
    const auto it = cells_.find(Key(c.x(), c.y(), c.z()));
    return it == cells_.end() ? kNone : it->second;
  }

 private:
  Eigen::Vector3i Cell(const Eigen::Vector3d& p) const {
    return Eigen::Vector3i(static_cast<int>(std::floor(p.x() / cell_)),
                           static_cast<int>(std::floor(p.y() / cell_)),
                           static_cast<int>(std::floor(p.z() / cell_)));
  }
  static uint64_t Key(int x, int y, int z) {
    return (uint64_t(uint32_t(x) & 0x1FFFFF) << 42) | (uint64_t(uint32_t(y) & 0x1FFFFF) << 21) |
           (uint32_t(z) & 0x1FFFFF);
  }
  double cell_;
  std::unordered_map<uint64_t, std::vector<uint32_t>> cells_;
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

Eigen::Vector3d Frustum::Sample(std::mt19937_64* rng) const {
  std::uniform_real_distribution<double> uniform(0.0, 1.0);
  // Cross-sections grow as z^2: z = far * u^(1/3) and uniform x/z, y/z give a uniform density.
  const double z = far_ * std::cbrt(uniform(*rng));
  const double x = x_lo_ + (x_hi_ - x_lo_) * uniform(*rng),
               y = y_lo_ + (y_hi_ - y_lo_) * uniform(*rng);
  return cam_from_world_rotation_.transpose() *
         (Eigen::Vector3d(x, y, 1.0) * z - cam_from_world_translation_);
}

std::vector<std::vector<uint32_t>> FrustumSampleSets(const std::vector<CameraView>& views,
                                                     const FrustumOptions& options,
                                                     size_t* num_samples) {
  std::vector<Frustum> frustums;
  frustums.reserve(views.size());
  for (const CameraView& v : views) frustums.emplace_back(v, options.far_m);
  std::vector<std::vector<uint32_t>> sets(views.size());
  if (frustums.empty()) return sets;
  std::vector<double> volumes;
  for (const Frustum& f : frustums) volumes.push_back(f.Volume());
  std::nth_element(volumes.begin(), volumes.begin() + volumes.size() / 2, volumes.end());
  const double density = options.samples_per_frustum / volumes[volumes.size() / 2];
  const FrustumGrid grid(frustums, options.far_m);
  uint32_t next = 0;
  for (size_t f = 0; f < frustums.size(); ++f) {
    std::mt19937_64 rng(options.seed * 0x9E3779B97F4A7C15ull + f);
    const int count = static_cast<int>(std::lround(density * frustums[f].Volume()));
    for (int s = 0; s < count; ++s) {
      const Eigen::Vector3d p = frustums[f].Sample(&rng);
      const std::vector<uint32_t>& candidates = grid.Candidates(p);
      // Uniform density over the union: the point belongs to the lowest-numbered frustum containing
      // it.
      bool owned_earlier = false;
      for (uint32_t g : candidates) {
        if (g < f && frustums[g].Contains(p)) {
          owned_earlier = true;
          break;
        }
      }
      if (owned_earlier) continue;
      const uint32_t id = next++;
      for (uint32_t g : candidates)
        if (g == f || frustums[g].Contains(p)) sets[g].push_back(id);
    }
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
