#pragma once
// The stereo and optical-flow benchmarks' file formats, read into and written from OpenCV
// matrices. Every reader returns float32 values with unknown ground truth as +inf (the
// convention of naver/croco's stereoflow code: an unknown pixel is not finite and never enters a
// loss or a metric), rows top to bottom, and throws DataError naming the file and the problem on a
// malformed or truncated file.
//
//   PFM (Middlebury, ETH3D, SceneFlow): text header "Pf" (1 channel) or "PF" (3 channels), width,
//     height, a scale whose sign gives the byte order (negative: little-endian), then float32 rows
//     from the bottom row up. Stereo disparities in pixels; inf marks unknown pixels.
//   .flo (MPI-Sintel, FlyingChairs): float32 magic 202021.25, int32 width, int32 height, then (u,
//   v)
//     float32 pairs row by row, little-endian. Sintel marks unknown flow with |value| > 1e9.
//   KITTI 2012/2015 disparity: 16-bit grey PNG, disparity = value / 256, 0 = no ground truth.
//   KITTI flow: 16-bit 3-channel PNG in (R, G, B) = (u, v, valid), u = (R - 2^15) / 64.

#include <opencv2/core.hpp>
#include <string>

namespace xvc::benchmarks {

// CV_32FC1 or CV_32FC3.
cv::Mat ReadPfm(const std::string& path);
// Writes a CV_32FC1 or CV_32FC3 matrix as PFM (little-endian, scale -1), atomically.
void WritePfm(const std::string& path, const cv::Mat& values, bool little_endian = true);

// CV_32FC2 (u, v); pixels Sintel marks unknown (|u| or |v| > 1e9) are +inf in both channels.
cv::Mat ReadFlo(const std::string& path);
// Writes a CV_32FC2 matrix as .flo, atomically; non-finite values are written as 1e10 (unknown).
void WriteFlo(const std::string& path, const cv::Mat& flow);

// CV_32FC1 disparity in pixels, +inf where the PNG holds 0.
cv::Mat ReadKittiDisparity(const std::string& path);
// Disparities rounded to 1/256 px, clamped to [1/256, 255.996]; non-finite or <= 0 written as 0.
void WriteKittiDisparity(const std::string& path, const cv::Mat& disparity);

// CV_32FC2 (u, v) in pixels, +inf in both channels where the valid channel is 0.
cv::Mat ReadKittiFlow(const std::string& path);
// Flow rounded to 1/64 px and clamped to the format's range; non-finite pixels written invalid.
void WriteKittiFlow(const std::string& path, const cv::Mat& flow);

// An 8-bit grey image (a mask such as Middlebury's mask0nocc.png), checked for existence and
// decoding. `expected` (when not empty) is the size it must have.
cv::Mat ReadMask(const std::string& path, cv::Size expected = cv::Size());

// A colour image as 8-bit BGR (grey images, such as ETH3D's, are expanded to three channels);
// DataError when the file is missing, truncated or not an image.
cv::Mat ReadImage(const std::string& path);

// Middlebury's and ETH3D's calib.txt: key=value lines (cam0, cam1, doffs, baseline, width,
// height, ndisp, ...). Width, height and ndisp are read when present (0 otherwise).
struct StereoCalibration {
  int width = 0, height = 0, ndisp = 0;
  double baseline = 0.0, doffs = 0.0;
};
StereoCalibration ReadStereoCalibration(const std::string& path);

}  // namespace xvc::benchmarks
