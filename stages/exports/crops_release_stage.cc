#include "stages/exports/crops_release_stage.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <filesystem>
#include <sstream>
#include <unordered_map>

#include "cropping/extract.h"
#include "geometry/error.h"
#include "geometry/file_util.h"
#include "geometry/image_check.h"
#include "stages/catalogue/json_text.h"
#include "stages/exports/pair_exports.h"
#include "stages/framework/stage.h"
#include "stages/framework/stage_messages.h"

namespace xvc {
namespace fs = std::filesystem;

// ---------------------------------------------------------------------------------------------
// xvc-export, xvc-import-crops

int ExportCropsRelease(Catalogue* catalogue, const std::string& dataset, const std::string& path) {
  const std::string name = ExportedDataset(catalogue, dataset).name;
  Statement s = catalogue->db().Prepare(
      "SELECT c.pair_id, i1.path, i2.path, COALESCE(cp.reversed, 0), c.rotation, l1, r1, t1, "
      "b1, l2, r2, t2, b2 FROM crops c JOIN pairs p USING (pair_id) "
      "JOIN images i1 ON i1.image_id = p.image1_id JOIN images i2 ON i2.image_id = p.image2_id "
      "JOIN scenes s ON s.scene_id = p.scene_id JOIN datasets d ON d.dataset_id = s.dataset_id "
      "LEFT JOIN crop_pairs cp ON cp.pair_id = c.pair_id WHERE p.selected = 1 AND d.name = ?1 "
      "ORDER BY s.name, p.pair_id, c.crop_id");
  s.Bind(1, name);
  std::vector<ReleaseCropPair> pairs;
  // One header per run of crops of the same pair and rotation (crops carry their own rotation).
  int64_t last_pair = -1, last_rotation = 0;
  int lines = 0;
  while (s.Step()) {
    if (s.ColumnInt(0) != last_pair || s.ColumnInt(4) != last_rotation) {
      last_pair = s.ColumnInt(0);
      last_rotation = s.ColumnInt(4);
      ReleaseCropPair pair;
      const bool swap = s.ColumnInt(3) != 0;
      pair.image1 = s.ColumnText(swap ? 2 : 1);
      pair.image2 = s.ColumnText(swap ? 1 : 2);
      pair.rotation_deg = static_cast<int>(s.ColumnInt(4));
      pairs.push_back(std::move(pair));
    }
    auto v = [&](int column) { return static_cast<int>(s.ColumnInt(column)); };
    pairs.back().crops.emplace_back(CropRect{v(5), v(7), v(6), v(8)},
                                    CropRect{v(9), v(11), v(10), v(12)});
    ++lines;
  }
  WriteCropsRelease(path, pairs, "dataset " + name);
  return lines;
}

std::string ImportCropsOptions::Check() const {
  std::ostringstream problem;
  if (crops.empty()) problem << "crops (the crops_release.txt) is required; ";
  if (dataset.empty()) problem << "dataset (a name for the imported dataset) is required; ";
  if (root.empty()) problem << "root (the folder image paths are relative to) is required; ";
  if (scene_depth < 0) problem << "scene_depth must be >= 0; ";
  return JoinedProblems(problem);
}

ImportSummary ImportCropsRelease(Catalogue* catalogue, const ImportCropsOptions& options) {
  const std::vector<ReleaseCropPair> pairs = ReadCropsRelease(options.crops);
  const std::string root = fs::absolute(options.root).lexically_normal().string();
  if (!fs::is_directory(root)) throw DataError(root, "", "dataset root is not a folder");
  // Scene of a pair: the first scene_depth folders of its first image.
  auto scene_of = [&](const std::string& image) {
    if (options.scene_depth == 0) return std::string("all");
    std::string scene;
    int depth = 0;
    for (const auto& part : fs::path(image).parent_path()) {
      if (depth++ == options.scene_depth) break;
      scene += (scene.empty() ? "" : "/") + part.string();
    }
    return scene.empty() ? std::string("all") : scene;
  };
  std::map<std::string, std::vector<const ReleaseCropPair*>> by_scene;
  for (const ReleaseCropPair& pair : pairs) by_scene[scene_of(pair.image1)].push_back(&pair);

  ImportSummary summary;
  const int64_t dataset_id = catalogue->UpsertDataset(options.dataset, kImportedCropsKind, root);
  const std::string token_input = HashHex(ReadFileToString(options.crops));
  for (const auto& [scene_name, scene_pairs] : by_scene) {
    Transaction transaction(&catalogue->db());
    const int64_t scene_id = catalogue->UpsertScene(dataset_id, scene_name, scene_name, "");
    // Images in order of first appearance, with their size from the file header when present.
    std::vector<ImageRecord> images;
    std::unordered_map<std::string, size_t> index_of;
    int missing = 0, unreadable = 0;  // images not there; there but not a readable image
    auto image_index = [&](const std::string& path) {
      auto [it, inserted] = index_of.emplace(path, images.size());
      if (inserted) {
        ImageRecord image;
        image.path = path;
        image.camera_model = "UNKNOWN";
        image.session = scene_name;
        try {
          const ImageHeader header = CheckImage((fs::path(root) / path).string());
          image.width = header.width;
          image.height = header.height;
        } catch (const DataError& error) {
          std::error_code exists_error;
          ++(fs::exists(fs::path(root) / path, exists_error) ? unreadable : missing);
          SPDLOG_WARN("{}", error.what());
        }
        images.push_back(image);
      }
      return it->second;
    };
    for (const ReleaseCropPair* pair : scene_pairs) {
      image_index(pair->image1);
      image_index(pair->image2);
    }
    const std::vector<int64_t> ids = catalogue->ReplaceImages(scene_id, images);
    // Pairs (image1_id < image2_id), merging repeated headers of the same two images.
    std::map<std::pair<int64_t, int64_t>, size_t> pair_index;
    std::vector<PairRecord> records;
    std::vector<CropPairRecord> crop_pairs;
    // Each crop keeps its own header's rotation; a header listing the pair in the other order than
    // the first one had gets its rectangles swapped and its rotation inverted, so that rect1 is
    // always on the pair's first image as the stored `reversed` flag says.
    struct ImportedCrop {
      CropRect rect1, rect2;
      int rotation_deg = 0;
    };
    std::vector<std::vector<ImportedCrop>> crops_of;
    for (const ReleaseCropPair* pair : scene_pairs) {
      const int64_t a = ids[index_of.at(pair->image1)], b = ids[index_of.at(pair->image2)];
      if (a == b) {
        SPDLOG_WARN("{}: pair of an image with itself skipped: {}", options.crops, pair->image1);
        continue;
      }
      const auto key = std::minmax(a, b);
      auto [it, inserted] = pair_index.emplace(key, records.size());
      if (inserted) {
        PairRecord record;
        record.scene_id = scene_id;
        record.image1_id = key.first;
        record.image2_id = key.second;
        record.selected = true;
        records.push_back(record);
        CropPairRecord crop_pair;
        crop_pair.status = "ok";
        crop_pair.source = "imported";
        crop_pair.rotation_deg = pair->rotation_deg;
        crop_pair.rotation_estimate_deg = pair->rotation_deg;
        crop_pair.reversed = a > b;
        crop_pairs.push_back(crop_pair);
        crops_of.emplace_back();
      }
      const bool flipped = (a > b) != crop_pairs[it->second].reversed;
      if (flipped) ++summary.headers_flipped;
      for (const auto& [rect1, rect2] : pair->crops) {
        if (flipped)
          crops_of[it->second].push_back({rect2, rect1, InverseQuarterTurn(pair->rotation_deg)});
        else
          crops_of[it->second].push_back({rect1, rect2, pair->rotation_deg});
      }
    }
    catalogue->ReplacePairs(scene_id, records);
    const std::vector<PairRecord> stored = catalogue->Pairs(scene_id);
    std::map<std::pair<int64_t, int64_t>, int64_t> pair_id;
    for (const PairRecord& p : stored) pair_id[{p.image1_id, p.image2_id}] = p.pair_id;
    std::vector<CropRecord> crops;
    for (size_t k = 0; k < records.size(); ++k) {
      crop_pairs[k].pair_id = pair_id.at({records[k].image1_id, records[k].image2_id});
      crop_pairs[k].num_correspondences = 0;
      for (const ImportedCrop& imported : crops_of[k]) {
        CropRecord crop;
        crop.pair_id = crop_pairs[k].pair_id;
        crop.rect1 = imported.rect1;
        crop.rect2 = imported.rect2;
        crop.rotation_deg = imported.rotation_deg;
        crop.quality = 1.0;
        crops.push_back(crop);
      }
    }
    catalogue->ReplaceCrops(scene_id, crop_pairs, crops);
    nlohmann::json info = {{"imported_from", fs::absolute(options.crops).string()},
                           {"pairs", records.size()},
                           {"crops", crops.size()},
                           {"images_missing", missing},
                           {"images_unreadable", unreadable}};
    catalogue->SetSceneInfo(scene_id, JsonText(info));
    catalogue->SetSceneStatus(scene_id, "ok", "", "");
    // Recorded as this unit's crops run, so that xvc-extract's resume logic sees its input.
    StageRunRecord run;
    run.stage = "crops";
    run.unit = options.dataset + "/" + scene_name;
    run.config =
        JsonText(nlohmann::json({{"imported_from", fs::absolute(options.crops).string()}}));
    run.config_hash = HashHex(run.config + token_input);
    run.started = run.finished = NowIso8601();
    run.status = "done";
    run.message = "imported " + std::to_string(crops.size()) + " crops of " +
                  std::to_string(records.size()) + " pairs";
    run.run_token = NewRunToken();
    catalogue->RecordStageRun(run);
    transaction.Commit();
    ++summary.scenes;
    summary.pairs += static_cast<int>(records.size());
    summary.crops += static_cast<int>(crops.size());
    summary.images += static_cast<int>(images.size());
    summary.images_missing += missing;
    summary.images_unreadable += unreadable;
  }
  return summary;
}

}  // namespace xvc
