#include "cropping/correspondence.h"

#include <algorithm>
#include <cmath>
#include <opencv2/calib3d.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "geometry/render.h"

namespace xvc {
namespace {

std::string Joined(std::ostringstream& problem) {
  std::string text = problem.str();
  if (!text.empty()) text.resize(text.size() - 2);
  return text;
}

// Keeps the strongest keypoints of each grid cell.
std::vector<cv::KeyPoint> SpreadOverGrid(std::vector<cv::KeyPoint> keypoints, int width, int height,
                                         const ImageMatchingOptions& options) {
  std::vector<std::vector<cv::KeyPoint>> cells(options.grid_cols * options.grid_rows);
  for (const cv::KeyPoint& k : keypoints) {
    const int cx =
        std::clamp(static_cast<int>(k.pt.x * options.grid_cols / width), 0, options.grid_cols - 1);
    const int cy =
        std::clamp(static_cast<int>(k.pt.y * options.grid_rows / height), 0, options.grid_rows - 1);
    cells[cy * options.grid_cols + cx].push_back(k);
  }
  std::vector<cv::KeyPoint> kept;
  for (auto& cell : cells) {
    std::sort(cell.begin(), cell.end(),
              [](const cv::KeyPoint& a, const cv::KeyPoint& b) { return a.response > b.response; });
    if (static_cast<int>(cell.size()) > options.max_keypoints_per_cell)
      cell.resize(options.max_keypoints_per_cell);
    kept.insert(kept.end(), cell.begin(), cell.end());
  }
  return kept;
}

cv::Mat Grey(const cv::Mat& image) {
  if (image.channels() == 1) return image;
  cv::Mat grey;
  cv::cvtColor(image, grey, image.channels() == 4 ? cv::COLOR_BGRA2GRAY : cv::COLOR_BGR2GRAY);
  return grey;
}

}  // namespace

cv::Mat RenderDepthMap(const EmbreeScene& scene, const PinholeCamera& camera,
                       const Rigid3d& cam_from_world) {
  RenderOptions options;
  options.num_threads = 1;  // callers parallelise over pairs
  const SurfaceShader flat = [](uint32_t, float, float, const Eigen::Vector3f&) {
    return Eigen::Vector3f(0, 0, 0);
  };
  return RenderFrame(scene, flat, camera, cam_from_world, options).depth_m;
}

std::string DepthCorrespondenceOptions::Check() const {
  std::ostringstream problem;
  if (stride_px < 1) problem << "stride_px must be >= 1; ";
  if (!(relative_tolerance > 0 && relative_tolerance < 1))
    problem << "relative_tolerance must be in (0, 1); ";
  return Joined(problem);
}

bool TrueMatch(const cv::Mat& depth1_m, const PinholeCamera& camera1,
               const Eigen::Matrix3d& rotation21, const Eigen::Vector3d& translation21,
               const cv::Mat& depth2_m, const PinholeCamera& camera2, int x, int y,
               double relative_tolerance, Eigen::Vector2f* pixel2) {
  const float d1 = depth1_m.at<float>(y, x);
  if (!(d1 > 0)) return false;
  const Eigen::Vector3d p1 = camera1.RayInCam(Eigen::Vector2d(x + 0.5, y + 0.5)) * d1;
  const Eigen::Vector3d p2 = rotation21 * p1 + translation21;
  const auto pixel = camera2.Project(p2);
  if (!pixel || !camera2.Contains(*pixel)) return false;
  const float d2 = depth2_m.at<float>(static_cast<int>(pixel->y()), static_cast<int>(pixel->x()));
  if (!(d2 > 0) || std::abs(d2 - p2.z()) > relative_tolerance * p2.z()) return false;
  *pixel2 = pixel->cast<float>();
  return true;
}

std::vector<Correspondence> DepthCorrespondences(
    const cv::Mat& depth1_m, const PinholeCamera& camera1, const Rigid3d& cam1_from_world,
    const cv::Mat& depth2_m, const PinholeCamera& camera2, const Rigid3d& cam2_from_world,
    const DepthCorrespondenceOptions& options) {
  const Rigid3d cam2_from_cam1 = cam2_from_world * cam1_from_world.Inverse();
  const Eigen::Matrix3d rotation = cam2_from_cam1.RotationMatrix();
  std::vector<Correspondence> result;
  const int offset = options.stride_px / 2;
  for (int y = offset; y < depth1_m.rows; y += options.stride_px) {
    for (int x = offset; x < depth1_m.cols; x += options.stride_px) {
      Eigen::Vector2f pixel2;
      if (TrueMatch(depth1_m, camera1, rotation, cam2_from_cam1.translation, depth2_m, camera2, x,
                    y, options.relative_tolerance, &pixel2)) {
        result.push_back({Eigen::Vector2f(x + 0.5f, y + 0.5f), pixel2});
      }
    }
  }
  return result;
}

double TrueCropShare(const cv::Mat& depth1_m, const PinholeCamera& camera1,
                     const Rigid3d& cam1_from_world, const cv::Mat& depth2_m,
                     const PinholeCamera& camera2, const Rigid3d& cam2_from_world,
                     const CropRect& rect1, const CropRect& rect2, int stride,
                     double relative_tolerance) {
  const Rigid3d cam2_from_cam1 = cam2_from_world * cam1_from_world.Inverse();
  const Eigen::Matrix3d rotation = cam2_from_cam1.RotationMatrix();
  int64_t total = 0, inside = 0;
  const int top = std::max(0, rect1.top), bottom = std::min(depth1_m.rows, rect1.bottom);
  const int left = std::max(0, rect1.left), right = std::min(depth1_m.cols, rect1.right);
  for (int y = top; y < bottom; y += stride) {
    for (int x = left; x < right; x += stride) {
      ++total;
      Eigen::Vector2f pixel2;
      if (TrueMatch(depth1_m, camera1, rotation, cam2_from_cam1.translation, depth2_m, camera2, x,
                    y, relative_tolerance, &pixel2) &&
          rect2.Contains(pixel2))
        ++inside;
    }
  }
  return total > 0 ? static_cast<double>(inside) / total : 0.0;
}

std::string ImageMatchingOptions::Check() const {
  std::ostringstream problem;
  if (grid_cols < 1 || grid_rows < 1) problem << "grid_cols and grid_rows must be >= 1; ";
  if (max_keypoints_per_cell < 1) problem << "max_keypoints_per_cell must be >= 1; ";
  if (!(ratio > 0 && ratio <= 1)) problem << "ratio must be in (0, 1]; ";
  if (!(guided_ratio > 0 && guided_ratio <= 1)) problem << "guided_ratio must be in (0, 1]; ";
  if (!(ransac_threshold_px > 0)) problem << "ransac_threshold_px must be > 0; ";
  if (!(guided_epipolar_px > 0)) problem << "guided_epipolar_px must be > 0; ";
  if (max_image_side_px < 64) problem << "max_image_side_px must be >= 64; ";
  return Joined(problem);
}

std::vector<Correspondence> MatchImages(const cv::Mat& image1, const cv::Mat& image2,
                                        const ImageMatchingOptions& options,
                                        ImageMatchingStats* stats) {
  ImageMatchingStats local;
  if (!stats) stats = &local;
  *stats = {};
  cv::setNumThreads(1);  // callers parallelise over pairs
  cv::setRNGSeed(7);
  const cv::Ptr<cv::SIFT> sift = cv::SIFT::create(0, 3, 0.02, 10, 1.6);

  struct View {
    cv::Mat grey;
    double scale = 1;  // original pixels per matched pixel
    std::vector<cv::KeyPoint> keypoints;
    cv::Mat descriptors;
  };
  auto prepare = [&](const cv::Mat& image) {
    View view;
    view.grey = Grey(image);
    const int side = std::max(view.grey.cols, view.grey.rows);
    if (side > options.max_image_side_px) {
      view.scale = static_cast<double>(side) / options.max_image_side_px;
      cv::resize(view.grey, view.grey, cv::Size(), 1 / view.scale, 1 / view.scale, cv::INTER_AREA);
    }
    std::vector<cv::KeyPoint> all;
    sift->detect(view.grey, all);
    view.keypoints = SpreadOverGrid(std::move(all), view.grey.cols, view.grey.rows, options);
    if (!view.keypoints.empty()) sift->compute(view.grey, view.keypoints, view.descriptors);
    return view;
  };
  View v1 = prepare(image1), v2 = prepare(image2);
  stats->keypoints1 = static_cast<int>(v1.keypoints.size());
  stats->keypoints2 = static_cast<int>(v2.keypoints.size());
  if (v1.keypoints.size() < 8 || v2.keypoints.size() < 8) return {};

  cv::BFMatcher matcher(cv::NORM_L2);
  std::vector<std::vector<cv::DMatch>> forward, backward;
  matcher.knnMatch(v1.descriptors, v2.descriptors, forward, 2);
  matcher.knnMatch(v2.descriptors, v1.descriptors, backward, 1);
  std::vector<int> match_of1(v1.keypoints.size(), -1);
  std::vector<cv::Point2f> pts1, pts2;
  std::vector<int> idx1, idx2;
  for (const auto& m : forward) {
    if (m.size() < 2 || m[0].distance >= options.ratio * m[1].distance) continue;
    const int i = m[0].queryIdx, j = m[0].trainIdx;
    if (backward[j].empty() || backward[j][0].trainIdx != i) continue;  // mutual
    pts1.push_back(v1.keypoints[i].pt);
    pts2.push_back(v2.keypoints[j].pt);
    idx1.push_back(i);
    idx2.push_back(j);
  }
  stats->ratio_matches = static_cast<int>(pts1.size());
  if (pts1.size() < 8) return {};
  std::vector<uchar> inlier_mask;
  const cv::Mat f = cv::findFundamentalMat(pts1, pts2, cv::FM_RANSAC, options.ransac_threshold_px,
                                           0.999, 2000, inlier_mask);
  if (f.rows != 3 || f.cols != 3) return {};
  const Eigen::Matrix3d fundamental = [&] {
    Eigen::Matrix3d m;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) m(r, c) = f.at<double>(r, c);
    return m;
  }();

  std::vector<Correspondence> result;
  std::vector<char> used2(v2.keypoints.size(), 0);
  for (size_t k = 0; k < pts1.size(); ++k) {
    if (!inlier_mask[k]) continue;
    match_of1[idx1[k]] = idx2[k];
    used2[idx2[k]] = 1;
    result.push_back(
        {Eigen::Vector2f(pts1[k].x, pts1[k].y), Eigen::Vector2f(pts2[k].x, pts2[k].y)});
  }
  stats->verified = static_cast<int>(result.size());

  // Densification: each unmatched keypoint of image 1 against the unused keypoints of image 2 near
  // its epipolar line, with a relaxed ratio among those candidates.
  for (size_t i = 0; i < v1.keypoints.size(); ++i) {
    if (match_of1[i] >= 0) continue;
    const Eigen::Vector3d line =
        fundamental * Eigen::Vector3d(v1.keypoints[i].pt.x, v1.keypoints[i].pt.y, 1.0);
    const double norm = std::hypot(line.x(), line.y());
    if (!(norm > 0)) continue;
    float best = std::numeric_limits<float>::max(), second = best;
    int best_j = -1;
    const cv::Mat d1 = v1.descriptors.row(static_cast<int>(i));
    for (size_t j = 0; j < v2.keypoints.size(); ++j) {
      if (used2[j]) continue;
      const cv::Point2f& p = v2.keypoints[j].pt;
      if (std::abs(line.x() * p.x + line.y() * p.y + line.z()) / norm > options.guided_epipolar_px)
        continue;
      const float d =
          static_cast<float>(cv::norm(d1, v2.descriptors.row(static_cast<int>(j)), cv::NORM_L2));
      if (d < best) {
        second = best;
        best = d;
        best_j = static_cast<int>(j);
      } else if (d < second) {
        second = d;
      }
    }
    // A lone candidate must still be a good descriptor match on its own.
    const bool accept = best_j >= 0 && (second == std::numeric_limits<float>::max()
                                            ? best < 200.0f
                                            : best < options.guided_ratio * second);
    if (!accept) continue;
    used2[best_j] = 1;
    result.push_back({Eigen::Vector2f(v1.keypoints[i].pt.x, v1.keypoints[i].pt.y),
                      Eigen::Vector2f(v2.keypoints[best_j].pt.x, v2.keypoints[best_j].pt.y)});
    ++stats->densified;
  }
  // Back to original pixels (OpenCV keypoint coordinates put pixel centres at integers: +0.5).
  for (Correspondence& c : result) {
    c.pixel1 = (c.pixel1.array() + 0.5f) * static_cast<float>(v1.scale);
    c.pixel2 = (c.pixel2.array() + 0.5f) * static_cast<float>(v2.scale);
  }
  return result;
}

}  // namespace xvc
