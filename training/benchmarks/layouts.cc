#include "training/benchmarks/layouts.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <stdexcept>

#include "geometry/error.h"
#include "training/benchmarks/formats.h"

namespace xvc::benchmarks {
namespace fs = std::filesystem;
namespace {

bool IsFile(const fs::path& path) {
  std::error_code error;
  return fs::is_regular_file(path, error);
}

std::string Relative(const fs::path& path, const fs::path& root) {
  std::string name = path.lexically_relative(root).generic_string();
  return name.empty() || name == "." ? path.filename().string() : name;
}

// Folders at most `depth` levels under root (root included), sorted.
std::vector<fs::path> FoldersUnder(const fs::path& root, int depth) {
  std::vector<fs::path> folders = {root};
  std::error_code error;
  for (auto it = fs::recursive_directory_iterator(root, error); !error && it != fs::end(it);
       it.increment(error)) {
    if (it.depth() >= depth) it.disable_recursion_pending();
    if (it->is_directory(error)) folders.push_back(it->path());
  }
  std::sort(folders.begin(), folders.end());
  return folders;
}

std::vector<fs::path> FilesIn(const fs::path& folder) {
  std::vector<fs::path> files;
  std::error_code error;
  for (auto it = fs::directory_iterator(folder, error); !error && it != fs::end(it);
       it.increment(error)) {
    if (it->is_regular_file(error)) files.push_back(it->path());
  }
  std::sort(files.begin(), files.end());
  return files;
}

bool EndsWith(const std::string& text, const std::string& suffix) {
  return text.size() >= suffix.size() &&
         text.compare(text.size() - suffix.size(), suffix.size(), suffix) == 0;
}

std::vector<BenchmarkPair> Middlebury(const fs::path& root) {
  std::vector<BenchmarkPair> pairs;
  for (const fs::path& folder : FoldersUnder(root, 4)) {
    if (!IsFile(folder / "im0.png") || !IsFile(folder / "im1.png")) continue;
    BenchmarkPair pair;
    pair.name = Relative(folder, root);
    pair.image1 = (folder / "im0.png").string();
    pair.image2 = (folder / "im1.png").string();
    for (const char* name : {"disp0GT.pfm", "disp0.pfm"}) {
      if (IsFile(folder / name)) {
        pair.ground_truth = (folder / name).string();
        break;
      }
    }
    pair.ground_truth_format = "pfm";
    if (IsFile(folder / "mask0nocc.png")) {
      pair.nonoccluded = (folder / "mask0nocc.png").string();
      pair.nonoccluded_format = "mask";
    }
    pairs.push_back(pair);
  }
  return pairs;
}

std::vector<BenchmarkPair> Eth3d(const fs::path& root) {
  std::vector<BenchmarkPair> pairs;
  for (const char* split : {"two_view_training", "two_view_test"}) {
    const fs::path images = root / split;
    const fs::path truth = root / (std::string(split) + "_gt");
    std::error_code error;
    if (!fs::is_directory(images, error)) continue;
    for (auto it = fs::directory_iterator(images, error); !error && it != fs::end(it);
         it.increment(error)) {
      const fs::path folder = it->path();
      if (!IsFile(folder / "im0.png") || !IsFile(folder / "im1.png")) continue;
      BenchmarkPair pair;
      pair.name = std::string(split) + "/" + folder.filename().string();
      pair.image1 = (folder / "im0.png").string();
      pair.image2 = (folder / "im1.png").string();
      const fs::path gt = truth / folder.filename();
      if (IsFile(gt / "disp0GT.pfm")) pair.ground_truth = (gt / "disp0GT.pfm").string();
      pair.ground_truth_format = "pfm";
      if (IsFile(gt / "mask0nocc.png")) {
        pair.nonoccluded = (gt / "mask0nocc.png").string();
        pair.nonoccluded_format = "mask";
      }
      pairs.push_back(pair);
    }
  }
  return pairs;
}

// KITTI: ground truth named <id>_10.png in truth_all (occluded pixels included) and truth_noc.
std::vector<BenchmarkPair> Kitti(const fs::path& root, Task task, const char* left,
                                 const char* right, const char* truth_all, const char* truth_noc,
                                 const std::string& format) {
  std::vector<BenchmarkPair> pairs;
  const fs::path training = root / "training";
  for (const fs::path& file : FilesIn(training / truth_all)) {
    const std::string stem = file.filename().string();
    if (!EndsWith(stem, "_10.png")) continue;
    const std::string id = stem.substr(0, stem.size() - 7);
    BenchmarkPair pair;
    pair.name = id;
    pair.image1 = (training / left / (id + "_10.png")).string();
    pair.image2 = task == Task::kStereo ? (training / right / (id + "_10.png")).string()
                                        : (training / left / (id + "_11.png")).string();
    pair.ground_truth = file.string();
    pair.ground_truth_format = format;
    if (IsFile(training / truth_noc / stem)) {
      pair.nonoccluded = (training / truth_noc / stem).string();
      pair.nonoccluded_format = format;
    }
    pairs.push_back(pair);
  }
  return pairs;
}

std::vector<BenchmarkPair> SceneFlow(const fs::path& root, const std::string& pass) {
  std::vector<BenchmarkPair> pairs;
  const fs::path frames = root / ("frames_" + pass + "pass");
  std::error_code error;
  if (!fs::is_directory(frames, error)) return pairs;
  for (auto it = fs::recursive_directory_iterator(frames, error); !error && it != fs::end(it);
       it.increment(error)) {
    const fs::path file = it->path();
    if (file.extension() != ".png" || file.parent_path().filename() != "left") continue;
    const fs::path relative = file.lexically_relative(frames);
    BenchmarkPair pair;
    pair.name = (relative.parent_path().parent_path() / file.stem()).generic_string();
    pair.image1 = file.string();
    pair.image2 = (file.parent_path().parent_path() / "right" / file.filename()).string();
    const fs::path gt = (root / "disparity" / relative).replace_extension(".pfm");
    if (IsFile(gt)) pair.ground_truth = gt.string();
    pair.ground_truth_format = "pfm";
    pairs.push_back(pair);
  }
  return pairs;
}

std::vector<BenchmarkPair> Sintel(const fs::path& root, const std::string& pass) {
  std::vector<BenchmarkPair> pairs;
  const fs::path frames = root / "training" / pass;
  std::error_code error;
  if (!fs::is_directory(frames, error)) return pairs;
  for (auto it = fs::directory_iterator(frames, error); !error && it != fs::end(it);
       it.increment(error)) {
    const fs::path scene = it->path();
    const std::string scene_name = scene.filename().string();
    const std::vector<fs::path> files = FilesIn(scene);
    for (size_t k = 0; k + 1 < files.size(); ++k) {
      if (files[k].extension() != ".png") continue;
      BenchmarkPair pair;
      pair.name = scene_name + "/" + files[k].stem().string();
      pair.image1 = files[k].string();
      // Consecutive frames: frame_0001 with frame_0002.
      const std::string stem = files[k].stem().string();
      const size_t digits = stem.find_last_not_of("0123456789") + 1;
      if (digits == stem.size()) continue;
      const int number = std::stoi(stem.substr(digits));
      std::string next = std::to_string(number + 1);
      next.insert(0, std::max<int>(0, static_cast<int>(stem.size() - digits - next.size())), '0');
      const fs::path second = scene / (stem.substr(0, digits) + next + ".png");
      if (!IsFile(second)) continue;
      pair.image2 = second.string();
      const fs::path flow = root / "training" / "flow" / scene_name / (stem + ".flo");
      if (IsFile(flow)) pair.ground_truth = flow.string();
      pair.ground_truth_format = "flo";
      const fs::path occlusion = root / "training" / "occlusions" / scene_name / (stem + ".png");
      if (IsFile(occlusion)) {
        pair.nonoccluded = occlusion.string();
        pair.nonoccluded_format = "occlusion";
      }
      pairs.push_back(pair);
    }
  }
  return pairs;
}

std::vector<BenchmarkPair> FlyingChairs(const fs::path& root) {
  std::vector<BenchmarkPair> pairs;
  const fs::path data = fs::is_directory(root / "data") ? root / "data" : root;
  for (const fs::path& file : FilesIn(data)) {
    const std::string name = file.filename().string();
    if (!EndsWith(name, "_img1.ppm")) continue;
    const std::string id = name.substr(0, name.size() - 9);
    BenchmarkPair pair;
    pair.name = id;
    pair.image1 = file.string();
    pair.image2 = (data / (id + "_img2.ppm")).string();
    if (IsFile(data / (id + "_flow.flo"))) pair.ground_truth = (data / (id + "_flow.flo")).string();
    pair.ground_truth_format = "flo";
    pairs.push_back(pair);
  }
  return pairs;
}

std::vector<BenchmarkPair> Rendered(const fs::path& root, Task task) {
  std::vector<BenchmarkPair> pairs;
  const char* truth = task == Task::kStereo ? "disp0GT.pfm" : "flow.flo";
  for (const fs::path& folder : FoldersUnder(root, 2)) {
    if (!IsFile(folder / "im0.png") || !IsFile(folder / "im1.png") || !IsFile(folder / truth))
      continue;
    BenchmarkPair pair;
    pair.name = Relative(folder, root);
    pair.image1 = (folder / "im0.png").string();
    pair.image2 = (folder / "im1.png").string();
    pair.ground_truth = (folder / truth).string();
    pair.ground_truth_format = task == Task::kStereo ? "pfm" : "flo";
    if (IsFile(folder / "mask0nocc.png")) {
      pair.nonoccluded = (folder / "mask0nocc.png").string();
      pair.nonoccluded_format = "mask";
    }
    pairs.push_back(pair);
  }
  return pairs;
}

cv::Mat ReadTruth(const std::string& path, const std::string& format) {
  if (format == "pfm") {
    cv::Mat values = ReadPfm(path);
    if (values.channels() != 1)
      throw DataError(path, "", "expected a one-channel (Pf) disparity map, found PF (3 channels)");
    // Middlebury and SceneFlow store positive disparities; <= 0 is no ground truth (as inf).
    values.forEach<float>([](float& d, const int*) {
      if (!(std::isfinite(d) && d > 0.0f)) d = std::numeric_limits<float>::infinity();
    });
    return values;
  }
  if (format == "pfm_disparity_as_flow") {
    // A rectified pair read as two frames: the left pixel x is at x - d in the right image.
    const cv::Mat disparity = ReadTruth(path, "pfm");
    cv::Mat flow(disparity.size(), CV_32FC2);
    constexpr float kUnknown = std::numeric_limits<float>::infinity();
    for (int row = 0; row < disparity.rows; ++row) {
      const float* d = disparity.ptr<float>(row);
      cv::Vec2f* uv = flow.ptr<cv::Vec2f>(row);
      for (int col = 0; col < disparity.cols; ++col)
        uv[col] = std::isfinite(d[col]) ? cv::Vec2f(-d[col], 0.0f) : cv::Vec2f(kUnknown, kUnknown);
    }
    return flow;
  }
  if (format == "flo") return ReadFlo(path);
  if (format == "kitti_disparity") return ReadKittiDisparity(path);
  if (format == "kitti_flow") return ReadKittiFlow(path);
  throw std::invalid_argument("unknown ground-truth format '" + format + "'");
}

}  // namespace

std::string TaskName(Task task) { return task == Task::kStereo ? "stereo" : "flow"; }

std::vector<std::string> BenchmarkNames() {
  return {"middlebury", "eth3d",  "kitti2012",    "kitti2015",
          "sceneflow",  "sintel", "flyingchairs", "rendered"};
}

std::vector<BenchmarkPair> ListBenchmark(const std::string& benchmark, Task task,
                                         const std::string& root_text, const std::string& pass) {
  // Middlebury's and ETH3D's rectified pairs double as flow pairs (u = -disparity, v = 0).
  const bool stereo_as_flow =
      task == Task::kFlow && (benchmark == "middlebury" || benchmark == "eth3d");
  const bool stereo_only = benchmark == "sceneflow";
  const bool flow_only = benchmark == "sintel" || benchmark == "flyingchairs";
  const std::vector<std::string> names = BenchmarkNames();
  if (std::find(names.begin(), names.end(), benchmark) == names.end())
    throw std::invalid_argument("unknown benchmark '" + benchmark + "'");
  if ((stereo_only && task != Task::kStereo) || (flow_only && task != Task::kFlow)) {
    throw std::invalid_argument(benchmark + " has " + (stereo_only ? "stereo" : "optical-flow") +
                                " ground truth only, not " + TaskName(task));
  }
  if (pass != "final" && pass != "clean")
    throw std::invalid_argument("pass must be final or clean, not '" + pass + "'");
  const fs::path root(root_text);
  std::error_code error;
  if (!fs::is_directory(root, error)) throw DataError(root_text, "", "benchmark folder not found");
  std::vector<BenchmarkPair> pairs;
  std::string looked_for;
  if (benchmark == "middlebury") {
    pairs = Middlebury(root);
    looked_for = "folders with im0.png and im1.png (MiddEval3 or Middlebury 2014)";
  } else if (benchmark == "eth3d") {
    pairs = Eth3d(root);
    looked_for = "two_view_training/<scene>/im0.png and im1.png";
  } else if (benchmark == "kitti2012") {
    pairs =
        task == Task::kStereo
            ? Kitti(root, task, "colored_0", "colored_1", "disp_occ", "disp_noc", "kitti_disparity")
            : Kitti(root, task, "colored_0", "", "flow_occ", "flow_noc", "kitti_flow");
    looked_for =
        task == Task::kStereo ? "training/disp_occ/<id>_10.png" : "training/flow_occ/<id>_10.png";
  } else if (benchmark == "kitti2015") {
    pairs =
        task == Task::kStereo
            ? Kitti(root, task, "image_2", "image_3", "disp_occ_0", "disp_noc_0", "kitti_disparity")
            : Kitti(root, task, "image_2", "", "flow_occ", "flow_noc", "kitti_flow");
    looked_for =
        task == Task::kStereo ? "training/disp_occ_0/<id>_10.png" : "training/flow_occ/<id>_10.png";
  } else if (benchmark == "sceneflow") {
    pairs = SceneFlow(root, pass);
    looked_for = "frames_" + pass + "pass/.../left/*.png";
  } else if (benchmark == "sintel") {
    pairs = Sintel(root, pass);
    looked_for = "training/" + pass + "/<scene>/frame_NNNN.png";
  } else if (benchmark == "flyingchairs") {
    pairs = FlyingChairs(root);
    looked_for = "data/NNNNN_img1.ppm";
  } else {
    pairs = Rendered(root, task);
    looked_for = std::string("<pair>/im0.png, im1.png and ") +
                 (task == Task::kStereo ? "disp0GT.pfm" : "flow.flo");
  }
  if (pairs.empty()) {
    throw DataError(root_text, "", "no " + benchmark + " pair found: looked for " + looked_for);
  }
  if (stereo_as_flow) {
    for (BenchmarkPair& pair : pairs)
      if (pair.ground_truth_format == "pfm") pair.ground_truth_format = "pfm_disparity_as_flow";
  }
  std::sort(pairs.begin(), pairs.end(),
            [](const BenchmarkPair& a, const BenchmarkPair& b) { return a.name < b.name; });
  return pairs;
}

GroundTruth LoadGroundTruth(const BenchmarkPair& pair, cv::Size image_size) {
  GroundTruth truth;
  if (pair.ground_truth.empty()) return truth;
  truth.values = ReadTruth(pair.ground_truth, pair.ground_truth_format);
  if (truth.values.size() != image_size) {
    throw DataError(pair.ground_truth, "",
                    "ground truth is " + std::to_string(truth.values.cols) + " x " +
                        std::to_string(truth.values.rows) + ", the image " +
                        std::to_string(image_size.width) + " x " +
                        std::to_string(image_size.height));
  }
  if (pair.nonoccluded.empty()) return truth;
  if (pair.nonoccluded_format == "mask" || pair.nonoccluded_format == "occlusion") {
    const cv::Mat mask = ReadMask(pair.nonoccluded, image_size);
    truth.nonoccluded =
        pair.nonoccluded_format == "mask" ? (mask == pair.nonoccluded_value) : (mask == 0);
    truth.nonoccluded /= 255;
  } else {
    const cv::Mat noc = ReadTruth(pair.nonoccluded, pair.nonoccluded_format);
    if (noc.size() != image_size)
      throw DataError(pair.nonoccluded, "",
                      "non-occluded ground truth differs in size from the image");
    truth.nonoccluded = cv::Mat(image_size, CV_8UC1);
    for (int row = 0; row < noc.rows; ++row) {
      const float* in = noc.ptr<float>(row);
      uchar* out = truth.nonoccluded.ptr<uchar>(row);
      for (int col = 0; col < noc.cols; ++col) out[col] = std::isfinite(in[col * noc.channels()]);
    }
  }
  return truth;
}

}  // namespace xvc::benchmarks
