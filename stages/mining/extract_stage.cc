#include "stages/mining/extract_stage.h"

#include <fcntl.h>
#include <signal.h>
#include <spdlog/spdlog.h>
#include <sys/file.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <set>
#include <sstream>
#include <unordered_map>

#include "cropping/extract.h"
#include "geometry/error.h"
#include "geometry/file_util.h"
#include "stages/framework/stage_messages.h"

namespace xvc {
namespace fs = std::filesystem;

// ---------------------------------------------------------------------------------------------
// xvc-extract

std::string ExtractOptions::Check() const {
  std::ostringstream problem;
  if (out.empty()) problem << "out (the output folder) is required; ";
  if (size < 16 || size > 4096) problem << "size must be in [16, 4096]; ";
  if (jpeg_quality < 1 || jpeg_quality > 100) problem << "jpeg_quality must be in [1, 100]; ";
  return JoinedProblems(problem);
}

nlohmann::json ExtractOptions::ToJson(const std::string& catalogue_folder) const {
  const fs::path absolute = fs::absolute(out).lexically_normal();
  std::string stored = absolute.string();
  if (!catalogue_folder.empty()) {
    const fs::path relative = absolute.lexically_relative(catalogue_folder);
    if (!relative.empty()) stored = relative.string();
  }
  return {{"out", stored},
          {"size", size},
          {"jpeg_quality", jpeg_quality},
          {"reduced_decode", reduced_decode}};
}

namespace {

// The listing parts of every catalogue that extracted into `out`, one file per catalogue, so that
// shards and separate catalogues sharing an output folder each contribute their crops and
// listing.txt is their union.
fs::path ListingPartsDir(const fs::path& out) { return out / ".xvc-listings"; }
fs::path ListingPart(const fs::path& out, const std::string& catalogue_path) {
  const std::string key =
      HashHex(fs::weakly_canonical(fs::absolute(catalogue_path)).lexically_normal().string());
  return ListingPartsDir(out) / ("catalogue-" + key + ".txt");
}

// Holds an exclusive flock on <out>/.xvc-listings/lock while listing parts are rewritten.
class ListingLock {
 public:
  explicit ListingLock(const fs::path& out) {
    fs::create_directories(ListingPartsDir(out));
    const std::string path = (ListingPartsDir(out) / "lock").string();
    fd_ = ::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
    if (fd_ < 0) throw DataError(path, "", std::string("cannot open: ") + std::strerror(errno));
    while (::flock(fd_, LOCK_EX) != 0) {
      if (errno != EINTR) {
        const int error = errno;
        ::close(fd_);
        throw DataError(path, "", std::string("cannot lock: ") + std::strerror(error));
      }
    }
  }
  ~ListingLock() {
    ::flock(fd_, LOCK_UN);
    ::close(fd_);
  }
  ListingLock(const ListingLock&) = delete;
  ListingLock& operator=(const ListingLock&) = delete;

 private:
  int fd_ = -1;
};

// The extracted crops under `out` (both files recorded), sorted by stem: (stem relative to out,
// path1, path2).
struct ExtractedCrop {
  std::string stem, path1, path2;
};
std::vector<ExtractedCrop> ExtractedUnder(Catalogue* catalogue, const std::string& out,
                                          const std::string& dataset) {
  const std::string prefix = (fs::path(out) / "").string();
  Statement s = catalogue->db().Prepare(
      "SELECT xvc_resolve(c.path1), xvc_resolve(c.path2) FROM crops c JOIN pairs p USING "
      "(pair_id) JOIN scenes s ON "
      "s.scene_id = p.scene_id JOIN datasets d ON d.dataset_id = s.dataset_id WHERE c.path1 IS "
      "NOT NULL AND c.path2 IS NOT NULL AND (?1 = '' OR d.name = ?1)");
  s.Bind(1, dataset);
  std::vector<ExtractedCrop> result;
  while (s.Step()) {
    ExtractedCrop crop{"", s.ColumnText(0), s.ColumnText(1)};
    if (crop.path1.rfind(prefix, 0) != 0 || crop.path1.size() < prefix.size() + 6) continue;
    crop.stem = crop.path1.substr(prefix.size(), crop.path1.size() - prefix.size() - 6);
    result.push_back(std::move(crop));
  }
  std::sort(result.begin(), result.end(),
            [](const ExtractedCrop& a, const ExtractedCrop& b) { return a.stem < b.stem; });
  result.erase(
      std::unique(result.begin(), result.end(),
                  [](const ExtractedCrop& a, const ExtractedCrop& b) { return a.stem == b.stem; }),
      result.end());
  return result;
}

// Removes the temporaries an interrupted run of xvc left under `out` (geometry/file_util.h's
// TemporaryPath) of files xvc records (or of listing files), when their writer is gone: on this
// host and PID namespace, no process with the pid and start time the name gives. Another host's or
// container's temporary is left alone unless it is older than a day (a writer holds one for the
// time of one file write). Nothing else is touched.
void RemoveOwnTemporaries(Catalogue* catalogue, const fs::path& out) {
  const auto day_ago = fs::file_time_type::clock::now() - std::chrono::hours(24);
  for (const auto& entry : fs::recursive_directory_iterator(out)) {
    if (!entry.is_regular_file()) continue;
    const std::string path = entry.path().string();
    std::string target;
    const TemporaryKind kind = ClassifyTemporary(path, &target);
    if (kind == TemporaryKind::kNotATemporary || kind == TemporaryKind::kLive) continue;
    const fs::path base = target;
    const bool ours = catalogue->IsWrittenFile(base.string()) || base == out / "listing.txt" ||
                      base.parent_path() == ListingPartsDir(out);
    if (!ours) continue;
    if (kind == TemporaryKind::kForeign) {
      std::error_code error;
      const auto written = fs::last_write_time(entry.path(), error);
      if (error || written > day_ago) continue;
      SPDLOG_INFO("removing the temporary {} of another host or container, untouched for a day",
                  path);
    } else {
      SPDLOG_INFO("removing the temporary {} left by an interrupted run", path);
    }
    fs::remove(entry.path());
  }
}

}  // namespace

StageSummary RunExtract(const ExtractOptions& options, const CommonStageOptions& common) {
  Catalogue catalogue(common.catalogue, Catalogue::OpenMode::kExisting);
  const fs::path out = fs::absolute(options.out).lexically_normal();
  fs::create_directories(out);
  RemoveOwnTemporaries(&catalogue, out);
  std::map<std::string, DatasetRecord> datasets;
  for (const DatasetRecord& d : catalogue.Datasets()) datasets[d.name] = d;

  StageContext context{"extract", "crops", options.ToJson(catalogue.folder()), common, {}};
  int not_eligible = 0;
  const std::vector<WorkUnit> units =
      SelectUnits(context, catalogue.Scenes(common.dataset), &not_eligible);
  SkipCounter skips;
  StageSummary summary =
      RunUnits(context, &catalogue, units, [&](const WorkUnit& unit) -> UnitWriter {
        const DatasetRecord& dataset = datasets.at(unit.dataset);
        std::vector<CropRecord> crops = catalogue.Crops(unit.scene_id);
        std::unordered_map<int64_t, ImageRecord> images;
        for (ImageRecord& image : catalogue.Images(unit.scene_id))
          images[image.image_id] = std::move(image);
        std::unordered_map<int64_t, PairRecord> pair_of;
        for (const PairRecord& p : catalogue.Pairs(unit.scene_id)) pair_of[p.pair_id] = p;
        std::unordered_map<int64_t, bool> reversed;
        for (const CropPairRecord& p : catalogue.CropPairs(unit.scene_id))
          reversed[p.pair_id] = p.reversed;
        // The pair's two images in extraction order.
        auto images_of = [&](const PairRecord& pair) {
          const bool swap = reversed.count(pair.pair_id) && reversed.at(pair.pair_id);
          return std::make_pair(&images.at(swap ? pair.image2_id : pair.image1_id),
                                &images.at(swap ? pair.image1_id : pair.image2_id));
        };

        // Crops by source image: each image of the scene is decoded once for every crop half cut
        // from it (at reduced size when all of them shrink by 2x or more), whichever pairs they
        // belong to. Every file this unit may write is recorded before it is written.
        struct Half {
          size_t crop;  // index into crops
          int side;     // 0: crop 1 (image 1), 1: crop 2 (image 2, turned)
        };
        std::unordered_map<int64_t, std::vector<Half>> halves_of;
        std::vector<int64_t> order;                                   // images in first-use order
        std::unordered_map<int64_t, size_t> slot_of_image;            // index into order
        std::vector<std::array<size_t, 2>> image_slot(crops.size());  // per crop and side
        std::vector<std::string> stems(crops.size()), planned;
        for (size_t k = 0; k < crops.size(); ++k) {
          crops[k].path1.clear();
          crops[k].path2.clear();
          const auto pair = pair_of.find(crops[k].pair_id);
          if (pair == pair_of.end() || !pair->second.selected) continue;
          const auto [image1, image2] = images_of(pair->second);
          stems[k] = CropFileStem(unit.dataset, unit.scene, image1->path, image2->path,
                                  crops[k].rect1, crops[k].rect2, crops[k].rotation_deg);
          planned.push_back((out / stems[k]).string() + "_1.jpg");
          planned.push_back((out / stems[k]).string() + "_2.jpg");
          for (const auto& [side, image] : {std::pair{0, image1}, std::pair{1, image2}}) {
            auto [it, added] = slot_of_image.try_emplace(image->image_id, order.size());
            if (added) order.push_back(image->image_id);
            halves_of[image->image_id].push_back({k, side});
            image_slot[k][side] = it->second;
          }
        }
        {
          Transaction transaction(&catalogue.db());
          catalogue.RecordWrittenFiles(unit.dataset, unit.scene, planned);
          transaction.Commit();
        }
        // Per crop and side: kWritten once its file is, kImageFailed or kOutside when it cannot be.
        // Each slot, like each image's failure, is set only by the one task of its image.
        enum : uint8_t { kPending, kWritten, kImageFailed, kOutside };
        std::vector<std::array<uint8_t, 2>> state(crops.size(), {kPending, kPending});
        std::vector<std::string> image_failure(order.size());  // the reason, counted per crop
        Progress progress("extract " + unit.name + " images", static_cast<int64_t>(order.size()),
                          common.progress);
        tbb::parallel_for(
            tbb::blocked_range<size_t>(0, order.size(), 1),
            [&](const tbb::blocked_range<size_t>& r) {
              for (size_t g = r.begin(); g != r.end(); ++g) {
                progress.Tick();
                const ImageRecord& image = images.at(order[g]);
                const std::vector<Half>& halves = halves_of.at(order[g]);
                auto fail_all = [&](const std::string& reason, const std::string& detail) {
                  SkipCounter::Log(unit.name, {reason, detail}, "image");
                  image_failure[g] = reason;
                  for (const Half& h : halves) state[h.crop][h.side] = kImageFailed;
                };
                const std::string path = (fs::path(dataset.root) / image.path).string();
                std::vector<CropRect> rects;
                for (const Half& h : halves)
                  rects.push_back(h.side == 0 ? crops[h.crop].rect1 : crops[h.crop].rect2);
                DecodedSource source;
                try {
                  source = DecodeForCrops(
                      path, options.reduced_decode ? ReducedDecodeScale(rects, options.size) : 1);
                } catch (const DataError& e) {
                  fail_all("unreadable image", e.what());
                  continue;
                }
                if (source.bgr.empty()) {
                  fail_all("unreadable image", path + ": cannot decode the image: " + source.error);
                  continue;
                }
                if (!source.warning.empty())
                  SPDLOG_WARN("{}: {}: decoded despite: {}", unit.name, path, source.warning);
                if (image.width > 0 &&
                    (source.full_width != image.width || source.full_height != image.height)) {
                  fail_all("image size disagrees with the catalogue",
                           path + " is " + std::to_string(source.full_width) + "x" +
                               std::to_string(source.full_height) + ", the catalogue says " +
                               std::to_string(image.width) + "x" + std::to_string(image.height));
                  continue;
                }
                for (size_t i = 0; i < halves.size(); ++i) {
                  const Half& h = halves[i];
                  const CropRecord& crop = crops[h.crop];
                  if (!rects[i].InsideImage(source.full_width, source.full_height)) {
                    state[h.crop][h.side] = kOutside;
                    continue;
                  }
                  const std::string file =
                      (out / stems[h.crop]).string() + (h.side == 0 ? "_1.jpg" : "_2.jpg");
                  WriteJpegAtomically(
                      file,
                      PrepareCrop(source, rects[i], h.side == 0 ? 0 : crop.rotation_deg,
                                  options.size),
                      options.jpeg_quality);
                  state[h.crop][h.side] = kWritten;
                }
              }
            });
        // A crop is extracted when both its files are; a lone half (the other image failed) goes.
        int written = 0;
        for (size_t k = 0; k < crops.size(); ++k) {
          if (stems[k].empty()) continue;
          const std::string stem = (out / stems[k]).string();
          if (state[k][0] == kWritten && state[k][1] == kWritten) {
            crops[k].path1 = stem + "_1.jpg";
            crops[k].path2 = stem + "_2.jpg";
            ++written;
            continue;
          }
          const int failed_side = state[k][0] == kImageFailed   ? 0
                                  : state[k][1] == kImageFailed ? 1
                                                                : -1;
          if (failed_side >= 0)
            skips.Count(image_failure[image_slot[k][failed_side]]);
          else
            skips.Add(unit.name,
                      {"crop outside the image", "crop " + std::to_string(crops[k].crop_id)});
          for (int side : {0, 1})
            if (state[k][side] == kWritten) fs::remove(stem + (side == 0 ? "_1.jpg" : "_2.jpg"));
        }
        progress.Finish();
        // Files this unit wrote earlier under `out` that no crop of it names any more (the crops
        // were redone, a pair was deselected, an image became unreadable).
        std::set<std::string> current;
        for (const CropRecord& crop : crops) {
          if (!crop.path1.empty()) current.insert(crop.path1);
          if (!crop.path2.empty()) current.insert(crop.path2);
        }
        std::vector<std::string> stale;
        for (const std::string& path :
             catalogue.WrittenFiles((out / "").string(), unit.dataset, unit.scene))
          if (!current.count(path)) stale.push_back(path);
        // Recorded files that are not there (planned for crops that could not be cut) are only
        // forgotten; the message counts what is removed.
        const auto on_disk = std::count_if(
            stale.begin(), stale.end(), [](const std::string& path) { return fs::exists(path); });
        const std::string text = std::to_string(written) + " crop pairs written of " +
                                 std::to_string(crops.size()) + " crops" +
                                 (on_disk == 0 ? std::string()
                                               : ", " + std::to_string(on_disk) +
                                                     " stale files of earlier runs removed");
        return [crops = std::move(crops), stale = std::move(stale), text](Catalogue& c) {
          c.SetCropPaths(crops);
          for (const std::string& path : stale) fs::remove(path);
          c.ForgetWrittenFiles(stale);
          return text;
        };
      });
  summary.not_eligible = not_eligible;
  summary.item_label = "crops";
  summary.item_skips = skips.counts();
  const int lines = WriteListing(&catalogue, out.string(), common.dataset);
  SPDLOG_INFO("{}: {} crop pairs listed", (out / "listing.txt").string(), lines);
  return summary;
}

int WriteListing(Catalogue* catalogue, const std::string& out_arg, const std::string& dataset) {
  const fs::path out = fs::absolute(out_arg).lexically_normal();
  ListingLock lock(out);
  // This catalogue's part, then the union of every part whose two files are on disk.
  std::string part;
  for (const ExtractedCrop& crop : ExtractedUnder(catalogue, out.string(), dataset))
    part += crop.stem + "\n";
  WriteFileAtomically(ListingPart(out, catalogue->path()).string(), part);
  std::set<std::string> stems;
  for (const auto& entry : fs::directory_iterator(ListingPartsDir(out))) {
    const std::string name = entry.path().filename().string();
    if (!entry.is_regular_file() || name.rfind("catalogue-", 0) != 0 ||
        entry.path().extension() != ".txt")
      continue;
    for (const std::string& stem : ReadLines(entry.path().string())) {
      if (stem.empty() || stems.count(stem)) continue;
      if (fs::is_regular_file(out / (stem + "_1.jpg")) &&
          fs::is_regular_file(out / (stem + "_2.jpg")))
        stems.insert(stem);
    }
  }
  std::string text = "# pair_path\n";
  for (const std::string& stem : stems) text += stem + "\n";
  WriteFileAtomically((out / "listing.txt").string(), text);
  return static_cast<int>(stems.size());
}

ExtractionCheck CheckExtraction(Catalogue* catalogue, const std::string& out_arg, bool prune) {
  const std::string out = fs::absolute(out_arg).lexically_normal().string();
  ExtractionCheck check;
  const std::vector<ExtractedCrop> crops = ExtractedUnder(catalogue, out, "");
  std::set<std::string> known;
  std::set<std::string> stems;
  for (const ExtractedCrop& crop : crops) {
    ++check.crops_extracted;
    stems.insert(crop.stem);
    for (const std::string& path : {crop.path1, crop.path2}) {
      known.insert(path);
      if (!fs::is_regular_file(path)) check.missing.push_back(path);
    }
  }
  // Orphans: files this catalogue records as written under `out` that no crop names. Only these
  // may be pruned; files xvc did not write are reported and left alone.
  std::vector<std::string> forgotten;
  for (const std::string& path : catalogue->WrittenFiles((fs::path(out) / "").string())) {
    if (known.count(path) || !fs::exists(path)) continue;
    check.orphaned.push_back(path);
    if (prune) {
      fs::remove(path);
      forgotten.push_back(path);
    }
  }
  if (!forgotten.empty()) {
    Transaction transaction(&catalogue->db());
    catalogue->ForgetWrittenFiles(forgotten);
    transaction.Commit();
  }
  const fs::path listing = fs::path(out) / "listing.txt";
  if (fs::exists(out)) {
    for (auto it = fs::recursive_directory_iterator(out); it != fs::recursive_directory_iterator();
         ++it) {
      if (it->is_directory() && it->path() == ListingPartsDir(out)) {
        it.disable_recursion_pending();
        continue;
      }
      if (!it->is_regular_file() || it->path() == listing) continue;
      const std::string path = it->path().lexically_normal().string();
      if (!known.count(path) && !catalogue->IsWrittenFile(path)) check.foreign.push_back(path);
    }
  }
  if (!fs::exists(listing)) {
    if (!crops.empty()) check.listing_problems.push_back(listing.string() + " is missing");
  } else {
    std::set<std::string> listed;
    for (const std::string& line : ReadLines(listing.string())) {
      if (line.empty() || line[0] == '#') continue;
      listed.insert(line);
      if (!fs::is_regular_file(fs::path(out) / (line + "_1.jpg")) ||
          !fs::is_regular_file(fs::path(out) / (line + "_2.jpg")))
        check.listing_problems.push_back("listed but not extracted: " + line);
    }
    for (const std::string& stem : stems)
      if (!listed.count(stem))
        check.listing_problems.push_back("extracted but not listed: " + stem);
  }
  std::sort(check.orphaned.begin(), check.orphaned.end());
  std::sort(check.foreign.begin(), check.foreign.end());
  return check;
}

}  // namespace xvc
