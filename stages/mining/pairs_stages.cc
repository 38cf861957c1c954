// xvc-overlap and xvc-select: both read a scene's rows, compute, and replace the scene's pairs or
// flags.
#include <spdlog/spdlog.h>

#include <unordered_map>

#include "geometry/file_util.h"
#include "stages/mining/scene_tracks.h"
#include "stages/mining/stages.h"

namespace xvc {

std::string OverlapStageOptions::Check() const {
  if (const std::string problem = overlap.Check(); !problem.empty()) return problem;
  if (same_session_factor > 1)
    return "same_session_factor must be <= 1 (< 0 = auto), got " +
           std::to_string(same_session_factor);
  return "";
}

nlohmann::json OverlapStageOptions::ToJson() const {
  return {{"min_iou", overlap.min_iou},
          {"min_shared", overlap.min_shared},
          {"max_camera_distance", overlap.max_camera_distance},
          {"same_session_factor", same_session_factor}};
}

std::string SelectStageOptions::Check() const {
  if (const std::string problem = selection.Check(); !problem.empty()) return problem;
  if (min_shared_tracks < 0)
    return "--min-shared-tracks must be >= 0, got " + std::to_string(min_shared_tracks);
  if (strategy != "greedy" && strategy != "random")
    return "--strategy must be greedy or random, got '" + strategy + "'";
  return "";
}

nlohmann::json SelectStageOptions::ToJson() const {
  return {{"min_score", selection.min_score},
          {"suppress_iou", selection.suppress_iou},
          {"min_shared_tracks", min_shared_tracks},
          {"strategy", strategy},
          {"random_seed", random_seed}};
}

StageSummary RunOverlap(const OverlapStageOptions& options, const CommonStageOptions& common) {
  Catalogue catalogue(common.catalogue, Catalogue::OpenMode::kExisting);
  StageContext context{"overlap", "visibility", options.ToJson(), common, {}};
  std::map<std::string, std::string> kind_of_dataset;
  for (const DatasetRecord& d : catalogue.Datasets()) kind_of_dataset[d.name] = d.kind;
  int not_eligible = 0;
  const std::vector<WorkUnit> units =
      SelectUnits(context, catalogue.Scenes(common.dataset), &not_eligible);
  StageSummary summary =
      RunUnits(context, &catalogue, units, [&](const WorkUnit& unit) -> UnitWriter {
        const std::vector<ImageRecord> images = catalogue.Images(unit.scene_id);
        std::map<int64_t, VisibleSet> visibility = catalogue.Visibility(unit.scene_id);
        std::vector<VisibleSet> sets;
        std::vector<Eigen::Vector3d> axes, centres;
        for (const ImageRecord& image : images) {
          auto it = visibility.find(image.image_id);
          if (it == visibility.end())
            throw std::runtime_error("image " + image.path +
                                     " has no visibility row (run xvc-visibility)");
          sets.push_back(std::move(it->second));
          axes.push_back(OpticalAxisInWorld(image.cam_from_world));
          centres.push_back(CameraCenterInWorld(image.cam_from_world));
        }
        OverlapOptions run_options = options.overlap;
        run_options.num_threads = common.threads;
        Progress progress("overlap " + unit.name + " images", static_cast<int64_t>(images.size()),
                          common.progress);
        const auto tick = [&progress] { progress.Tick(); };
        const std::vector<PairCandidate> candidates =
            run_options.max_camera_distance > 0
                ? ComputeCandidatePairsNearby(sets, axes, centres, run_options, tick)
                : ComputeCandidatePairs(sets, axes, run_options, tick);
        progress.Finish();
        std::vector<PairRecord> pairs;
        pairs.reserve(candidates.size());
        // Paper Sec. 3.1 (IndoorVL): the score of two images of the same capture session counts
        // x0.8, to favour pairs taken months apart. The stored IoU stays the true overlap: the
        // selection's suppression (IoU > 0.75) must see that two frames a second apart are
        // redundant; the factor belongs to the ranking.
        const double factor = options.same_session_factor >= 0 ? options.same_session_factor
                              : kind_of_dataset.at(unit.dataset) == "kapture" ? 0.8
                                                                              : 1.0;
        for (PairCandidate c : candidates) {
          if (factor != 1.0 && images[c.image1].session == images[c.image2].session)
            c.score = static_cast<float>(factor * CrocoScore(c.iou, c.angle_deg));
          PairRecord p;
          p.scene_id = unit.scene_id;
          p.image1_id = images[c.image1].image_id;
          p.image2_id = images[c.image2].image_id;
          p.iou = c.iou;
          p.angle_deg = c.angle_deg;
          p.score = c.score;
          pairs.push_back(p);
        }
        const std::string text =
            std::to_string(pairs.size()) + " candidate pairs among " +
            std::to_string(images.size()) +
            " images (IoU >= " + std::to_string(options.overlap.min_iou) +
            (run_options.max_camera_distance > 0
                 ? ", cameras <= " + std::to_string(run_options.max_camera_distance) + " apart"
                 : std::string()) +
            ")";
        return [pairs = std::move(pairs), text, scene_id = unit.scene_id](Catalogue& c) {
          c.ReplacePairs(scene_id, pairs);
          return text;
        };
      });
  summary.not_eligible = not_eligible;
  return summary;
}

StageSummary RunSelect(const SelectStageOptions& options, const CommonStageOptions& common) {
  Catalogue catalogue(common.catalogue, Catalogue::OpenMode::kExisting);
  std::map<std::string, DatasetRecord> datasets;
  for (const DatasetRecord& d : catalogue.Datasets()) datasets[d.name] = d;
  std::unordered_map<int64_t, SceneRecord> scene_of;
  for (const SceneRecord& s : catalogue.Scenes(common.dataset)) scene_of[s.scene_id] = s;
  StageContext context{"select", "overlap", options.ToJson(), common, {}};
  int not_eligible = 0;
  const std::vector<WorkUnit> units =
      SelectUnits(context, catalogue.Scenes(common.dataset), &not_eligible);
  StageSummary summary =
      RunUnits(context, &catalogue, units, [&](const WorkUnit& unit) -> UnitWriter {
        const std::vector<PairRecord> pairs = catalogue.Pairs(unit.scene_id);
        std::unordered_map<int64_t, uint32_t> index_of_image;
        std::vector<PairCandidate> candidates;
        candidates.reserve(pairs.size());
        auto index = [&index_of_image](int64_t image_id) {
          return index_of_image.emplace(image_id, static_cast<uint32_t>(index_of_image.size()))
              .first->second;
        };
        // Image indices must follow image ids so that ties break by (image1_id, image2_id).
        std::vector<int64_t> image_ids;
        for (const PairRecord& p : pairs) {
          image_ids.push_back(p.image1_id);
          image_ids.push_back(p.image2_id);
        }
        std::sort(image_ids.begin(), image_ids.end());
        for (int64_t id : image_ids) index(id);
        // The optional track gate: pairs sharing too few SfM tracks keep their IoU (suppression)
        // but can never be picked.
        std::vector<char> gated(pairs.size(), 0);
        int num_gated = 0;
        if (options.min_shared_tracks > 0) {
          const SceneRecord& scene = scene_of.at(unit.scene_id);
          const SceneTracks tracks =
              LoadSceneTracks(datasets.at(unit.dataset), scene, catalogue.Images(unit.scene_id));
          if (tracks.observations.empty()) {
            SPDLOG_WARN("{}: --min-shared-tracks {} ignored: the scene has no SfM observations",
                        unit.name, options.min_shared_tracks);
          } else {
            static const std::vector<Observation> kNone;
            auto of = [&](int64_t id) -> const std::vector<Observation>& {
              const auto it = tracks.observations.find(id);
              return it == tracks.observations.end() ? kNone : it->second;
            };
            for (size_t k = 0; k < pairs.size(); ++k) {
              const int shared =
                  ShareTracks(of(pairs[k].image1_id), of(pairs[k].image2_id), 0).num_shared();
              if (shared < options.min_shared_tracks) {
                gated[k] = 1;
                ++num_gated;
              }
            }
          }
        }
        for (size_t k = 0; k < pairs.size(); ++k) {
          const PairRecord& p = pairs[k];
          candidates.push_back({index(p.image1_id), index(p.image2_id), static_cast<float>(p.iou),
                                static_cast<float>(p.angle_deg),
                                gated[k] ? -1.0f : static_cast<float>(p.score)});
        }
        std::vector<size_t> selected = SelectDiversePairs(
            static_cast<uint32_t>(index_of_image.size()), candidates, options.selection);
        if (options.strategy == "random") {
          // As many as the greedy rule takes, drawn without the score or the suppression; the
          // scene's name in the seed gives each scene its own draw, the same on every run.
          const size_t count = selected.size();
          selected = SelectRandomPairs(static_cast<uint32_t>(index_of_image.size()), candidates,
                                       count, options.random_seed ^ Fnv1a64(unit.name));
        }
        std::vector<int64_t> selected_ids;
        for (size_t k : selected) selected_ids.push_back(pairs[k].pair_id);
        std::string text = std::to_string(selected_ids.size()) + " pairs selected of " +
                           std::to_string(pairs.size());
        if (options.strategy == "random") text += " (drawn at random, as many as the greedy rule)";
        if (options.min_shared_tracks > 0)
          text += " (" + std::to_string(num_gated) + " sharing fewer than " +
                  std::to_string(options.min_shared_tracks) + " SfM tracks not eligible)";
        return
            [selected_ids = std::move(selected_ids), text, scene_id = unit.scene_id](Catalogue& c) {
              c.SetSelected(scene_id, selected_ids);
              return text;
            };
      });
  summary.not_eligible = not_eligible;
  return summary;
}

}  // namespace xvc
