#include "pairing/overlap.h"

#include <pcl/kdtree/kdtree_flann.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <cmath>

#include "geometry/error.h"

namespace xvc {
namespace {

PairCandidate MakeCandidate(uint32_t i, uint32_t j, uint32_t shared, size_t size_i, size_t size_j,
                            const std::vector<Eigen::Vector3d>& axes) {
  PairCandidate c;
  c.image1 = i;
  c.image2 = j;
  c.iou = static_cast<float>(static_cast<double>(shared) /
                             static_cast<double>(size_i + size_j - shared));
  const double cosine = std::clamp(axes[i].dot(axes[j]), -1.0, 1.0);
  c.angle_deg = static_cast<float>(std::acos(cosine) * 180.0 / M_PI);
  c.score = static_cast<float>(c.iou * 4.0 * cosine * (1.0 - cosine));
  return c;
}

uint32_t MaxPointId(const std::vector<VisibleSet>& visible) {
  uint32_t max_point = 0;
  for (const VisibleSet& set : visible)
    if (!set.empty()) max_point = std::max(max_point, set.back());
  return max_point;
}

// Per-image candidate lists in image order: the result, sorted by (image1, image2).
std::vector<PairCandidate> Concatenate(const std::vector<std::vector<PairCandidate>>& per_image) {
  std::vector<PairCandidate> pairs;
  size_t total = 0;
  for (const auto& list : per_image) total += list.size();
  pairs.reserve(total);
  for (const auto& list : per_image) pairs.insert(pairs.end(), list.begin(), list.end());
  return pairs;
}

int ThreadCount(int requested) {
  return requested > 0 ? requested : tbb::this_task_arena::max_concurrency();
}

}  // namespace

std::string OverlapOptions::Check() const {
  if (!(min_iou >= 0 && min_iou <= 1))
    return "min_iou must be in [0, 1], got " + std::to_string(min_iou);
  if (min_shared < 1) return "min_shared must be >= 1, got " + std::to_string(min_shared);
  if (num_threads < 0) return "num_threads must be >= 0, got " + std::to_string(num_threads);
  if (!(max_camera_distance >= 0))
    return "max_camera_distance must be >= 0 (0 = no bound), got " +
           std::to_string(max_camera_distance);
  return "";
}

double CrocoScore(double iou, double angle_deg) {
  const double c = std::cos(angle_deg * M_PI / 180.0);
  return iou * 4.0 * c * (1.0 - c);
}

std::vector<PairCandidate> ComputeCandidatePairs(
    const std::vector<VisibleSet>& visible,
    const std::vector<Eigen::Vector3d>& optical_axes_in_world, const OverlapOptions& options,
    const std::function<void()>& on_image_done) {
  XVC_CHECK(visible.size() == optical_axes_in_world.size(), "one optical axis per image");
  XVC_CHECK(options.max_camera_distance == 0,
            "a camera-distance bound needs the camera centres: use ComputeCandidatePairsNearby");
  const uint32_t num_images = static_cast<uint32_t>(visible.size());
  const uint32_t max_point = MaxPointId(visible);

  // Inverted index in CSR form: for every point, the images that see it, in increasing image order.
  // Offsets are 64-bit: a scene's visible ids can sum past 2^32 (10^5 images seeing 5*10^4 points).
  std::vector<uint64_t> offsets(static_cast<size_t>(max_point) + 2, 0);
  for (const VisibleSet& set : visible)
    for (uint32_t p : set) ++offsets[p + 1];
  for (size_t p = 1; p < offsets.size(); ++p) offsets[p] += offsets[p - 1];
  std::vector<uint32_t> images_of_point(offsets.back());
  {
    std::vector<uint64_t> cursor(offsets.begin(), offsets.end() - 1);
    for (uint32_t i = 0; i < num_images; ++i)
      for (uint32_t p : visible[i]) images_of_point[cursor[p]++] = i;
  }

  std::vector<std::vector<PairCandidate>> per_image(num_images);
  tbb::task_arena arena(ThreadCount(options.num_threads));
  arena.execute([&] {
    tbb::parallel_for(
        tbb::blocked_range<uint32_t>(0, num_images, 4), [&](const tbb::blocked_range<uint32_t>& r) {
          std::vector<uint32_t> shared(num_images, 0);
          std::vector<uint32_t> touched;
          for (uint32_t i = r.begin(); i != r.end(); ++i) {
            touched.clear();
            for (uint32_t p : visible[i]) {
              const uint32_t* begin = images_of_point.data() + offsets[p];
              const uint32_t* end = images_of_point.data() + offsets[p + 1];
              // Images are sorted within the list: skip to those after i.
              const uint32_t* first = std::upper_bound(begin, end, i);
              for (const uint32_t* j = first; j != end; ++j) {
                if (shared[*j]++ == 0) touched.push_back(*j);
              }
            }
            std::sort(touched.begin(), touched.end());
            for (uint32_t j : touched) {
              const uint32_t count = shared[j];
              shared[j] = 0;
              if (count < options.min_shared) continue;
              const PairCandidate c = MakeCandidate(i, j, count, visible[i].size(),
                                                    visible[j].size(), optical_axes_in_world);
              if (c.iou >= options.min_iou) per_image[i].push_back(c);
            }
            if (on_image_done) on_image_done();
          }
        });
  });
  return Concatenate(per_image);
}

std::vector<std::vector<uint32_t>> NearbyCameras(
    const std::vector<Eigen::Vector3d>& camera_centres_in_world, double radius, int num_threads) {
  XVC_CHECK(radius > 0, "NearbyCameras needs a radius > 0");
  const size_t n = camera_centres_in_world.size();
  std::vector<std::vector<uint32_t>> neighbours(n);
  if (n < 2) return neighbours;
  // PCL stores float coordinates: search in coordinates relative to the centroid (large absolute
  // coordinates such as ENU or UTM values would lose centimetres) and confirm each hit in double.
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (const Eigen::Vector3d& c : camera_centres_in_world) centroid += c / static_cast<double>(n);
  pcl::PointCloud<pcl::PointXYZ>::Ptr cloud(new pcl::PointCloud<pcl::PointXYZ>);
  cloud->reserve(n);
  for (const Eigen::Vector3d& c : camera_centres_in_world) {
    XVC_CHECK(c.allFinite(), "NearbyCameras: camera centre is not finite");
    const Eigen::Vector3f r = (c - centroid).cast<float>();
    cloud->push_back(pcl::PointXYZ(r.x(), r.y(), r.z()));
  }
  pcl::KdTreeFLANN<pcl::PointXYZ> tree(/*sorted=*/false);
  tree.setInputCloud(cloud);
  // A float margin so that no pair within the radius is missed; the exact test follows.
  const float search_radius = static_cast<float>(radius * (1 + 1e-5) + 1e-6);
  tbb::task_arena arena(ThreadCount(num_threads));
  arena.execute([&] {
    tbb::parallel_for(
        tbb::blocked_range<size_t>(0, n, 64), [&](const tbb::blocked_range<size_t>& r) {
          std::vector<int> found;
          std::vector<float> squared;
          for (size_t i = r.begin(); i != r.end(); ++i) {
            tree.radiusSearch((*cloud)[i], search_radius, found, squared);
            std::vector<uint32_t>& list = neighbours[i];
            for (int j : found) {
              if (static_cast<size_t>(j) <= i) continue;
              if ((camera_centres_in_world[j] - camera_centres_in_world[i]).norm() <= radius)
                list.push_back(static_cast<uint32_t>(j));
            }
            std::sort(list.begin(), list.end());
          }
        });
  });
  return neighbours;
}

std::vector<PairCandidate> ComputeCandidatePairsNearby(
    const std::vector<VisibleSet>& visible,
    const std::vector<Eigen::Vector3d>& optical_axes_in_world,
    const std::vector<Eigen::Vector3d>& camera_centres_in_world, const OverlapOptions& options,
    const std::function<void()>& on_image_done) {
  XVC_CHECK(visible.size() == optical_axes_in_world.size(), "one optical axis per image");
  XVC_CHECK(visible.size() == camera_centres_in_world.size(), "one camera centre per image");
  XVC_CHECK(options.max_camera_distance > 0,
            "ComputeCandidatePairsNearby needs max_camera_distance > 0");
  const uint32_t num_images = static_cast<uint32_t>(visible.size());
  const std::vector<std::vector<uint32_t>> neighbours =
      NearbyCameras(camera_centres_in_world, options.max_camera_distance, options.num_threads);
  const uint32_t max_point = MaxPointId(visible);
  std::vector<std::vector<PairCandidate>> per_image(num_images);
  tbb::task_arena arena(ThreadCount(options.num_threads));
  arena.execute([&] {
    tbb::parallel_for(
        tbb::blocked_range<uint32_t>(0, num_images, 4), [&](const tbb::blocked_range<uint32_t>& r) {
          // Image i's set as a bitmap: each neighbour's count is then |V_j| bit probes, which is
          // several times faster than a merge of two long sorted lists.
          std::vector<uint64_t> bits(max_point / 64 + 1, 0);
          for (uint32_t i = r.begin(); i != r.end(); ++i) {
            const VisibleSet& a = visible[i];
            if (!a.empty() && !neighbours[i].empty())
              for (uint32_t p : a) bits[p >> 6] |= uint64_t{1} << (p & 63);
            for (uint32_t j : neighbours[i]) {
              const VisibleSet& b = visible[j];
              // Disjoint id ranges share nothing.
              if (a.empty() || b.empty() || a.back() < b.front() || b.back() < a.front()) continue;
              uint32_t shared = 0;
              for (uint32_t p : b) shared += (bits[p >> 6] >> (p & 63)) & 1;
              if (shared == 0 || shared < options.min_shared) continue;
              const PairCandidate c =
                  MakeCandidate(i, j, shared, a.size(), b.size(), optical_axes_in_world);
              if (c.iou >= options.min_iou) per_image[i].push_back(c);
            }
            for (uint32_t p : a) bits[p >> 6] = 0;
            if (on_image_done) on_image_done();
          }
        });
  });
  return Concatenate(per_image);
}

std::vector<PairCandidate> ComputeCandidatePairsNaive(
    const std::vector<VisibleSet>& visible,
    const std::vector<Eigen::Vector3d>& optical_axes_in_world, const OverlapOptions& options) {
  XVC_CHECK(visible.size() == optical_axes_in_world.size(), "one optical axis per image");
  std::vector<PairCandidate> pairs;
  const uint32_t n = static_cast<uint32_t>(visible.size());
  for (uint32_t i = 0; i < n; ++i) {
    for (uint32_t j = i + 1; j < n; ++j) {
      const VisibleSet& a = visible[i];
      const VisibleSet& b = visible[j];
      uint32_t shared = 0;
      size_t x = 0, y = 0;
      while (x < a.size() && y < b.size()) {
        if (a[x] < b[y])
          ++x;
        else if (b[y] < a[x])
          ++y;
        else {
          ++shared;
          ++x;
          ++y;
        }
      }
      if (shared < options.min_shared) continue;
      const PairCandidate c =
          MakeCandidate(i, j, shared, a.size(), b.size(), optical_axes_in_world);
      if (c.iou >= options.min_iou) pairs.push_back(c);
    }
  }
  return pairs;
}

}  // namespace xvc
