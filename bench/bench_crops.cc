// Crop generation and extraction on the selected pairs of a catalogue, one thread, cost split by
// step; extraction compared with its floor (decode the same images and encode the same number of
// 256x256 JPEGs with OpenCV, writing the files the same way) in the same run.
//
//   build/bench/bench_crops --catalogue demo-output/catalogue.sqlite [--max-pairs 0]
#include <CLI/CLI.hpp>
#include <cstdio>
#include <filesystem>
#include <map>
#include <opencv2/imgcodecs.hpp>

#include "bench/bench_util.h"
#include "cropping/correspondence.h"
#include "cropping/extract.h"
#include "geometry/file_util.h"
#include "geometry/mesh.h"
#include "stages/catalogue/catalogue.h"

using namespace xvc;
namespace fs = std::filesystem;

int main(int argc, char** argv) {
  std::string catalogue_path, out = "/tmp/xvc-bench-crops";
  int max_pairs = 0;
  CLI::App app("Crop generation and extraction benchmark");
  app.add_option("--catalogue", catalogue_path)->required();
  app.add_option("--max-pairs", max_pairs, "0 = all selected pairs");
  app.add_option("--out", out, "Scratch folder for the JPEGs");
  CLI11_PARSE(app, argc, argv);
  cv::setNumThreads(1);
  Catalogue catalogue(catalogue_path);
  std::map<std::string, DatasetRecord> datasets;
  for (const DatasetRecord& d : catalogue.Datasets()) datasets[d.name] = d;

  struct Times {
    double decode = 0, depth = 0, match = 0, fit = 0, ground_truth = 0;
  } geometry, matching;
  int pairs = 0, crops_geometry = 0, crops_matching = 0;
  double extract_decode = 0, extract_cut = 0, extract_encode = 0, floor_decode = 0,
         floor_encode = 0;
  int extracted = 0, width = 0, height = 0;
  fs::create_directories(out);
  for (const SceneRecord& scene : catalogue.Scenes()) {
    const DatasetRecord& dataset = datasets.at(scene.dataset);
    std::map<int64_t, ImageRecord> images;
    for (const ImageRecord& image : catalogue.Images(scene.scene_id))
      images[image.image_id] = image;
    const TriangleMesh mesh = ReadPly((fs::path(dataset.root) / scene.geometry_path).string());
    const EmbreeScene embree(mesh);
    for (const PairRecord& pair : catalogue.Pairs(scene.scene_id)) {
      if (!pair.selected || (max_pairs > 0 && pairs >= max_pairs)) continue;
      ++pairs;
      const ImageRecord& a = images.at(pair.image1_id);
      const ImageRecord& b = images.at(pair.image2_id);
      width = a.width;
      height = a.height;
      const std::string path1 = (fs::path(dataset.root) / a.path).string();
      const std::string path2 = (fs::path(dataset.root) / b.path).string();
      // Geometry source: structural check + two depth maps + reprojection + fit.
      cv::Mat depth1, depth2;
      std::vector<Correspondence> correspondences;
      geometry.depth += bench::Seconds([&] {
        depth1 = RenderDepthMap(embree, a.Pinhole(), a.cam_from_world);
        depth2 = RenderDepthMap(embree, b.Pinhole(), b.cam_from_world);
      });
      geometry.match += bench::Seconds([&] {
        correspondences = DepthCorrespondences(depth1, a.Pinhole(), a.cam_from_world, depth2,
                                               b.Pinhole(), b.cam_from_world, {});
      });
      PairCrops crops;
      geometry.fit += bench::Seconds([&] {
        crops = GenerateCrops(correspondences, a.width, a.height, b.width, b.height, {});
      });
      geometry.ground_truth += bench::Seconds([&] {
        for (const CropPair& c : crops.crops)
          TrueCropShare(depth1, a.Pinhole(), a.cam_from_world, depth2, b.Pinhole(),
                        b.cam_from_world, c.rect1, c.rect2);
      });
      crops_geometry += static_cast<int>(crops.crops.size());
      // Matching source: decode grey + SIFT matching + fit.
      cv::Mat grey1, grey2;
      matching.decode += bench::Seconds([&] {
        grey1 = cv::imread(path1, cv::IMREAD_GRAYSCALE | cv::IMREAD_IGNORE_ORIENTATION);
        grey2 = cv::imread(path2, cv::IMREAD_GRAYSCALE | cv::IMREAD_IGNORE_ORIENTATION);
      });
      matching.match += bench::Seconds([&] { correspondences = MatchImages(grey1, grey2, {}); });
      PairCrops matched;
      matching.fit += bench::Seconds([&] {
        matched = GenerateCrops(correspondences, a.width, a.height, b.width, b.height, {});
      });
      crops_matching += static_cast<int>(matched.crops.size());

      // Extraction of the geometry crops, and its floor.
      cv::Mat colour1, colour2;
      extract_decode += bench::Seconds([&] {
        colour1 = cv::imread(path1, cv::IMREAD_COLOR | cv::IMREAD_IGNORE_ORIENTATION);
        colour2 = cv::imread(path2, cv::IMREAD_COLOR | cv::IMREAD_IGNORE_ORIENTATION);
      });
      std::vector<cv::Mat> cut;
      extract_cut += bench::Seconds([&] {
        for (const CropPair& c : crops.crops) {
          cut.push_back(PrepareCrop(colour1, c.rect1, 0, 256));
          cut.push_back(PrepareCrop(colour2, c.rect2, c.rotation_deg, 256));
        }
      });
      extract_encode += bench::Seconds([&] {
        for (size_t k = 0; k < cut.size(); ++k)
          WriteJpegAtomically(out + "/x" + std::to_string(k) + ".jpg", cut[k], 95);
      });
      extracted += static_cast<int>(crops.crops.size());
      floor_decode += bench::Seconds([&] {
        colour1 = cv::imread(path1, cv::IMREAD_COLOR | cv::IMREAD_IGNORE_ORIENTATION);
        colour2 = cv::imread(path2, cv::IMREAD_COLOR | cv::IMREAD_IGNORE_ORIENTATION);
      });
      const cv::Mat same_size = colour1(cv::Rect(0, 0, 256, 256)).clone();
      floor_encode += bench::Seconds([&] {
        for (size_t k = 0; k < cut.size(); ++k) {
          std::vector<uchar> bytes;
          cv::imencode(".jpg", same_size, bytes, {cv::IMWRITE_JPEG_QUALITY, 95});
          WriteFileAtomically(out + "/f" + std::to_string(k) + ".jpg",
                              std::string(bytes.begin(), bytes.end()));
        }
      });
    }
  }
  auto ms = [&](double s) { return 1000.0 * s / std::max(1, pairs); };
  std::printf("catalogue %s: %d selected pairs, images %dx%d, one thread\n", catalogue_path.c_str(),
              pairs, width, height);
  const double g_total = geometry.depth + geometry.match + geometry.fit;
  std::printf(
      "generation, geometry: %d crops, %.1f crops/s (%.1f pairs/s); per pair: depth maps %.1f ms, "
      "reprojection %.1f ms, fit %.1f ms; ground truth %.1f ms extra\n",
      crops_geometry, crops_geometry / g_total, pairs / g_total, ms(geometry.depth),
      ms(geometry.match), ms(geometry.fit), ms(geometry.ground_truth));
  const double m_total = matching.decode + matching.match + matching.fit;
  std::printf(
      "generation, matching: %d crops, %.1f crops/s (%.1f pairs/s); per pair: decode %.1f ms, "
      "match %.1f ms, fit %.1f ms\n",
      crops_matching, crops_matching / m_total, pairs / m_total, ms(matching.decode),
      ms(matching.match), ms(matching.fit));
  const double e_total = extract_decode + extract_cut + extract_encode;
  const double f_total = floor_decode + floor_encode;
  std::printf(
      "extraction: %d crop pairs, %.1f crop pairs/s; per pair: decode %.1f ms, cut+resize %.1f ms, "
      "encode+write %.1f ms\n",
      extracted, extracted / e_total, ms(extract_decode), ms(extract_cut), ms(extract_encode));
  std::printf(
      "floor (decode + encode the same counts): %.1f crop pairs/s; extraction / floor time = "
      "%.2f\n",
      extracted / f_total, e_total / f_total);
  fs::remove_all(out);
  return 0;
}
