#include "stages/catalogue/merge.h"

#include <filesystem>
#include <set>
#include <stdexcept>

#include "stages/catalogue/catalogue.h"

namespace xvc {
namespace {

bool SameRoot(const std::string& a, const std::string& b) {
  auto normal = [](const std::string& p) {
    std::string n = std::filesystem::path(p).lexically_normal().string();
    while (n.size() > 1 && n.back() == '/') n.pop_back();
    return n;
  };
  return a == b || normal(a) == normal(b);
}

}  // namespace

MergeSummary MergeCatalogues(const std::string& target, const std::vector<std::string>& inputs) {
  MergeSummary summary;
  Catalogue catalogue(target);
  Database& db = catalogue.db();
  for (const std::string& input : inputs) {
    if (!std::filesystem::exists(input))
      throw std::runtime_error(input + ": input catalogue does not exist");
    if (std::filesystem::equivalent(input, target))
      throw std::runtime_error(input + ": cannot merge a catalogue into itself");
    {
      // Inputs are only read: an input at another schema version is refused, not migrated.
      Catalogue check(input, Catalogue::OpenMode::kReadOnly);
    }
    db.Prepare("ATTACH DATABASE ?1 AS src").Bind(1, ReadOnlyUri(input)).Run();
    try {
      Transaction transaction(&db);
      // Datasets: matched by name; the same name with another root (compared as normalised
      // paths: "/x/" is "/x") or kind is another dataset, not a shard of this one.
      {
        Statement datasets = db.Prepare(
            "SELECT s.name, s.kind, s.root, m.kind, m.root FROM src.datasets s JOIN main.datasets "
            "m ON m.name = s.name");
        while (datasets.Step()) {
          if (datasets.ColumnText(1) == datasets.ColumnText(3) &&
              SameRoot(datasets.ColumnText(2), datasets.ColumnText(4)))
            continue;
          throw std::runtime_error(
              input + ": dataset '" + datasets.ColumnText(0) + "' is " + datasets.ColumnText(1) +
              " at " + datasets.ColumnText(2) + " there but " + datasets.ColumnText(3) + " at " +
              datasets.ColumnText(4) + " in " + target +
              "; shards of one dataset share its root (rename one dataset in its manifest to "
              "keep both)");
        }
      }
      db.Execute(
          "INSERT INTO datasets(name, kind, root) SELECT name, kind, root FROM src.datasets WHERE "
          "true ON CONFLICT(name) DO NOTHING");
      // The manifest a dataset was ingested from (report provenance): the target's stays.
      db.Execute(
          "INSERT INTO meta(key, value) SELECT key, value FROM src.meta WHERE key LIKE "
          "'manifest:%' ON CONFLICT(key) DO NOTHING");
      {
        Statement datasets = db.Prepare("SELECT COUNT(*) FROM src.datasets");
        datasets.Step();
        summary.datasets += static_cast<int>(datasets.ColumnInt(0));
      }
      // Which of the input's scenes replace the target's: every new scene; not a failed one over
      // a good one; not one whose stage runs are the target's already (the same results, merged
      // before: merging again changes nothing, ids included).
      db.Execute("CREATE TEMP TABLE take (src_id INTEGER PRIMARY KEY, unit TEXT NOT NULL)");
      {
        auto runs_of = [&](const char* schema, const std::string& unit) {
          Statement runs = db.Prepare(std::string("SELECT stage || ' ' || run_token FROM ") +
                                      schema + ".stage_runs WHERE unit = ?1 ORDER BY 1");
          runs.Bind(1, unit);
          std::vector<std::string> tokens;
          while (runs.Step()) tokens.push_back(runs.ColumnText(0));
          return tokens;
        };
        // The stages that completed on the unit (done runs), by name.
        auto done_stages = [&](const char* schema, const std::string& unit) {
          Statement runs = db.Prepare(std::string("SELECT stage FROM ") + schema +
                                      ".stage_runs WHERE unit = ?1 AND status = 'done'");
          runs.Bind(1, unit);
          std::set<std::string> stages;
          while (runs.Step()) stages.insert(runs.ColumnText(0));
          return stages;
        };
        Statement scenes = db.Prepare(
            "SELECT s.scene_id, sd.name || '/' || s.name, s.status, m.status FROM src.scenes s "
            "JOIN src.datasets sd USING (dataset_id) JOIN main.datasets md ON md.name = sd.name "
            "LEFT JOIN main.scenes m ON m.dataset_id = md.dataset_id AND m.name = s.name");
        Statement take = db.Prepare("INSERT INTO temp.take VALUES (?1, ?2)");
        while (scenes.Step()) {
          const std::string unit = scenes.ColumnText(1);
          if (!scenes.ColumnIsNull(3)) {
            if (scenes.ColumnText(2) == "failed" && scenes.ColumnText(3) == "ok") {
              summary.kept_over_failed.push_back(unit);
              continue;
            }
            if (runs_of("src", unit) == runs_of("main", unit)) {
              ++summary.scenes_unchanged;
              continue;
            }
            // A copy that completed fewer stages never replaces one that completed more: the
            // target's later results (pairs, crops, ...) would go.
            const std::set<std::string> in_input = done_stages("src", unit);
            std::string missing;
            for (const std::string& stage : done_stages("main", unit))
              if (!in_input.count(stage)) missing += (missing.empty() ? "" : ", ") + stage;
            if (!missing.empty()) {
              summary.kept_more_complete.push_back(unit + " (the input lacks " + missing + ")");
              continue;
            }
          }
          take.Bind(1, scenes.ColumnInt(0)).Bind(2, unit).Run();
        }
      }
      // Scene id map: src scene -> target scene (replacing any existing scene of the same name).
      db.Execute("CREATE TEMP TABLE scene_map (src_id INTEGER PRIMARY KEY, dst_id INTEGER)");
      db.Execute("CREATE TEMP TABLE image_map (src_id INTEGER PRIMARY KEY, dst_id INTEGER)");
      db.Execute(
          "DELETE FROM main.scenes WHERE scene_id IN (SELECT m.scene_id FROM main.scenes m "
          "JOIN main.datasets md ON md.dataset_id = m.dataset_id JOIN src.scenes s ON s.name = "
          "m.name JOIN temp.take t ON t.src_id = s.scene_id "
          "JOIN src.datasets sd ON sd.dataset_id = s.dataset_id AND sd.name = md.name)");
      db.Execute("DELETE FROM main.stage_runs WHERE unit IN (SELECT unit FROM temp.take)");
      db.Execute(
          "INSERT INTO main.scenes(dataset_id, name, path, geometry_path, status, failed_stage, "
          "failure_reason, info) "
          "SELECT md.dataset_id, s.name, s.path, s.geometry_path, s.status, s.failed_stage, "
          "s.failure_reason, s.info "
          "FROM src.scenes s JOIN temp.take t ON t.src_id = s.scene_id JOIN src.datasets sd "
          "USING (dataset_id) JOIN main.datasets md ON md.name = sd.name "
          "ORDER BY sd.name, s.name");
      db.Execute(
          "INSERT INTO scene_map SELECT s.scene_id, m.scene_id FROM src.scenes s JOIN temp.take t "
          "ON t.src_id = s.scene_id JOIN src.datasets sd USING (dataset_id) "
          "JOIN main.datasets md ON md.name = sd.name JOIN main.scenes m ON m.dataset_id = "
          "md.dataset_id AND m.name = s.name");
      summary.scenes += db.Changes();
      db.Execute(
          "INSERT INTO main.images(scene_id, path, width, height, camera_model, params, qw, qx, "
          "qy, qz, tx, ty, tz, "
          "timestamp, session) SELECT sm.dst_id, i.path, i.width, i.height, i.camera_model, "
          "i.params, i.qw, i.qx, "
          "i.qy, i.qz, i.tx, i.ty, i.tz, i.timestamp, i.session FROM src.images i JOIN scene_map "
          "sm ON sm.src_id = i.scene_id "
          "ORDER BY i.image_id");
      summary.images += db.Changes();
      db.Execute(
          "INSERT INTO image_map SELECT i.image_id, m.image_id FROM src.images i JOIN scene_map sm "
          "ON sm.src_id = i.scene_id "
          "JOIN main.images m ON m.scene_id = sm.dst_id AND m.path = i.path");
      db.Execute(
          "INSERT INTO main.visibility(image_id, num_visible, point_ids) SELECT im.dst_id, "
          "v.num_visible, v.point_ids "
          "FROM src.visibility v JOIN image_map im ON im.src_id = v.image_id");
      db.Execute(
          "INSERT INTO main.pairs(scene_id, image1_id, image2_id, iou, angle_deg, score, selected) "
          "SELECT sm.dst_id, m1.dst_id, m2.dst_id, p.iou, p.angle_deg, p.score, p.selected FROM "
          "src.pairs p "
          "JOIN scene_map sm ON sm.src_id = p.scene_id JOIN image_map m1 ON m1.src_id = "
          "p.image1_id "
          "JOIN image_map m2 ON m2.src_id = p.image2_id ORDER BY p.pair_id");
      summary.pairs += db.Changes();
      db.Execute("CREATE TEMP TABLE pair_map (src_id INTEGER PRIMARY KEY, dst_id INTEGER)");
      db.Execute(
          "INSERT INTO pair_map SELECT p.pair_id, m.pair_id FROM src.pairs p JOIN image_map m1 ON "
          "m1.src_id = p.image1_id JOIN image_map m2 ON m2.src_id = p.image2_id JOIN main.pairs m "
          "ON m.image1_id = m1.dst_id AND m.image2_id = m2.dst_id");
      db.Execute(
          "INSERT INTO main.crop_pairs(pair_id, status, reason, source, rotation, "
          "rotation_estimate, num_correspondences, reversed, num_verified, shared_tracks) SELECT "
          "pm.dst_id, c.status, c.reason, c.source, c.rotation, c.rotation_estimate, "
          "c.num_correspondences, c.reversed, c.num_verified, c.shared_tracks FROM "
          "src.crop_pairs c JOIN "
          "pair_map pm ON pm.src_id = c.pair_id ORDER BY c.pair_id");
      // Crop ids of the scenes taken are new; the extracted files stay where the shard wrote
      // them (they are named after what the crops are), their stored paths rebased from the
      // input's folder to the target's.
      const std::string input_folder =
          std::filesystem::absolute(input).lexically_normal().parent_path().string();
      db.Prepare(
            "INSERT INTO main.crops(pair_id, l1, t1, r1, b1, l2, t2, r2, b2, rotation, quality, "
            "support, true_share, path1, path2, track_precision, track_covisible, track_count, "
            "angle, projected_precision, projected_count) "
            "SELECT pm.dst_id, l1, t1, r1, b1, l2, t2, r2, b2, rotation, quality, support, "
            "true_share, xvc_rebase(path1, ?1), xvc_rebase(path2, ?1), track_precision, "
            "track_covisible, track_count, angle, projected_precision, projected_count FROM "
            "src.crops c JOIN pair_map pm "
            "ON pm.src_id = c.pair_id ORDER BY c.crop_id")
          .Bind(1, input_folder)
          .Run();
      summary.crops += db.Changes();
      // Stage runs of the scenes taken, and of units that are no scene of the input (kept when
      // the target has them already).
      db.Execute(
          "INSERT INTO main.stage_runs(stage, unit, config_hash, config, started, finished, "
          "status, message, run_token) "
          "SELECT stage, unit, config_hash, config, started, finished, status, message, run_token "
          "FROM src.stage_runs r WHERE unit IN (SELECT unit FROM temp.take) OR unit NOT IN "
          "(SELECT sd.name || '/' || s.name FROM src.scenes s JOIN src.datasets sd USING "
          "(dataset_id)) ORDER BY run_id ON CONFLICT(stage, unit) DO NOTHING");
      summary.stage_runs += db.Changes();
      // The files the taken scenes' extraction wrote.
      db.Prepare(
            "INSERT INTO main.written_files(path, dataset, scene, recorded) SELECT "
            "xvc_rebase(path, ?1), dataset, scene, recorded FROM src.written_files WHERE dataset "
            "|| '/' || scene IN (SELECT unit FROM temp.take) ON CONFLICT(path) DO "
            "UPDATE SET dataset = excluded.dataset, scene = excluded.scene")
          .Bind(1, input_folder)
          .Run();
      db.Execute("DROP TABLE temp.take");
      db.Execute(
          "INSERT INTO main.excluded_scenes(dataset, scene, reason) SELECT dataset, scene, reason "
          "FROM src.excluded_scenes WHERE true ON CONFLICT(dataset, scene) DO UPDATE SET reason = "
          "excluded.reason");
      db.Execute("DROP TABLE temp.scene_map");
      db.Execute("DROP TABLE temp.image_map");
      db.Execute("DROP TABLE temp.pair_map");
      transaction.Commit();
    } catch (...) {
      db.Execute("DETACH DATABASE src");
      throw;
    }
    db.Execute("DETACH DATABASE src");
    ++summary.inputs;
  }
  return summary;
}

}  // namespace xvc
