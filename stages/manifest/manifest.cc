#include "stages/manifest/manifest.h"

#include <fnmatch.h>

#include <algorithm>
#include <filesystem>

#include "geometry/file_util.h"
#include "stages/manifest/benchmark_scenes.h"
#include "stages/manifest/yaml_util.h"

namespace xvc {
namespace fs = std::filesystem;

namespace {

// Removes the benchmark test scenes of the kind (unless exclude_benchmarks: false) and the
// manifest's exclude_scenes from the scene list, recording why.
void ApplyExclusions(const std::string& path, const YAML::Node& root, DatasetManifest* manifest) {
  bool benchmarks = true;
  if (root["exclude_benchmarks"]) {
    const YAML::Node flag = root["exclude_benchmarks"];
    if (!flag.IsScalar() || (flag.as<std::string>() != "true" && flag.as<std::string>() != "false"))
      throw DataError(path, LineLocation(YamlLine(flag)),
                      "key 'exclude_benchmarks': expected true or false");
    benchmarks = flag.as<std::string>() == "true";
  }
  std::map<std::string, std::string> excluded;
  if (root["exclude_scenes"]) {
    for (const std::string& scene : YamlStringList(path, root, "exclude_scenes"))
      excluded[scene] = "excluded by the manifest";
  }
  std::vector<std::string> kept;
  for (const std::string& scene : manifest->scenes) {
    const auto own = excluded.find(scene);
    if (own != excluded.end()) {
      manifest->excluded[scene] = own->second;
      continue;
    }
    if (const BenchmarkScene* known =
            benchmarks ? BenchmarkSceneOf(manifest->kind, scene) : nullptr) {
      manifest->excluded[scene] =
          std::string("test scene of ") + known->benchmark + " (" + known->source + ")";
      continue;
    }
    kept.push_back(scene);
  }
  manifest->scenes = std::move(kept);
  for (const auto& [scene, reason] : manifest->excluded) manifest->scene_groups.erase(scene);
}

}  // namespace

namespace {

// What a folder holds, for the message of a glob that matches none of it: "a/, b/, notes.txt"
// (sorted, sub-folders marked, at most 10 names).
std::string FolderListing(const std::string& folder) {
  std::vector<std::string> names;
  std::error_code error;
  for (fs::directory_iterator it(folder, error), end; !error && it != end; it.increment(error))
    names.push_back(it->path().filename().string() + (it->is_directory(error) ? "/" : ""));
  std::sort(names.begin(), names.end());
  if (names.empty()) return "it is empty";
  std::string text = "it holds ";
  const size_t kShown = 10;
  for (size_t i = 0; i < std::min(names.size(), kShown); ++i)
    text.append((i == 0 ? "" : ", ") + names[i]);
  if (names.size() > kShown) text.append(", ... (" + std::to_string(names.size()) + " entries)");
  return text;
}

}  // namespace

std::string ManifestRoot(const std::string& path) {
  const YAML::Node root = LoadYamlFile(path);
  if (!root.IsMap()) throw DataError(path, "", "not a dataset manifest (a YAML mapping)");
  const std::string base = fs::absolute(fs::path(path)).parent_path().string();
  const std::string text = YamlString(path, root, "root", true);
  return ResolvePath(path, YamlLine(root["root"]), text, base);
}

DatasetManifest ReadManifest(const std::string& path) {
  const YAML::Node root = LoadYamlFile(path);
  CheckYamlKeys(path, root,
                {"name", "kind", "root", "scenes", "scene_glob", "scene_groups", "exclude_scenes",
                 "exclude_benchmarks", "description"},
                "a dataset manifest");
  DatasetManifest manifest;
  manifest.path = path;
  manifest.name = YamlString(path, root, "name", true);
  manifest.kind = YamlString(path, root, "kind", true);
  manifest.description = YamlString(path, root, "description", false);
  static const std::vector<std::string> kKinds = {"arkitscenes", "colmap", "megadepth", "kapture",
                                                  "streetview"};
  if (std::find(kKinds.begin(), kKinds.end(), manifest.kind) == kKinds.end()) {
    throw DataError(path, LineLocation(YamlLine(root["kind"])),
                    "key 'kind': unknown dataset kind '" + manifest.kind +
                        "' (supported: arkitscenes, colmap, megadepth, kapture, streetview)");
  }
  const std::string base = fs::absolute(fs::path(path)).parent_path().string();
  const std::string root_text = YamlString(path, root, "root", true);
  manifest.root = ResolvePath(path, YamlLine(root["root"]), root_text, base);
  if (!fs::is_directory(manifest.root)) {
    throw DataError(path, LineLocation(YamlLine(root["root"])),
                    "key 'root': folder '" + manifest.root + "' does not exist");
  }
  if (static_cast<int>(static_cast<bool>(root["scenes"])) + static_cast<bool>(root["scene_glob"]) +
          static_cast<bool>(root["scene_groups"]) >
      1) {
    throw DataError(path, LineLocation(YamlLine(root)),
                    "give one of 'scenes', 'scene_glob' and 'scene_groups'");
  }
  if (root["scene_groups"]) {
    const YAML::Node groups = root["scene_groups"];
    const std::string where = "key 'scene_groups'";
    if (manifest.kind != "kapture")
      throw DataError(path, LineLocation(YamlLine(groups)),
                      where + ": only kapture datasets group roots into scenes");
    if (!groups.IsMap() || groups.size() == 0)
      throw DataError(path, LineLocation(YamlLine(groups)),
                      where + ": expected a map of scene name -> list of kapture roots");
    for (const auto& entry : groups) {
      const std::string name = entry.first.as<std::string>();
      const int line = YamlLine(entry.second);
      if (!StaysUnderBase(name))
        throw DataError(path, LineLocation(line),
                        where + ": scene name '" + name + "' is not a relative name (no '..')");
      if (!entry.second.IsSequence() || entry.second.size() == 0)
        throw DataError(path, LineLocation(line),
                        where + ": scene '" + name + "' needs a non-empty list of kapture roots");
      std::vector<std::string> roots;
      for (const YAML::Node& item : entry.second) {
        if (!item.IsScalar())
          throw DataError(path, LineLocation(YamlLine(item)), where + ": roots are strings");
        const std::string kapture_root = item.as<std::string>();
        if (!StaysUnderBase(kapture_root))
          throw DataError(path, LineLocation(YamlLine(item)),
                          where + ": '" + kapture_root +
                              "' is not a folder below the root (no absolute paths, no '..')");
        if (std::find(roots.begin(), roots.end(), kapture_root) != roots.end())
          throw DataError(
              path, LineLocation(YamlLine(item)),
              where + ": '" + kapture_root + "' is listed twice in scene '" + name + "'");
        roots.push_back(kapture_root);
      }
      manifest.scenes.push_back(name);
      manifest.scene_groups[name] = roots;
    }
    ApplyExclusions(path, root, &manifest);
    return manifest;
  }
  if (root["scenes"]) {
    manifest.scenes = YamlStringList(path, root, "scenes");
    if (manifest.scenes.empty())
      throw DataError(path, LineLocation(YamlLine(root["scenes"])), "key 'scenes': empty list");
    for (const std::string& scene : manifest.scenes) {
      if (!StaysUnderBase(scene))
        throw DataError(path, LineLocation(YamlLine(root["scenes"])),
                        "key 'scenes': '" + scene +
                            "' is not a folder below the root (no absolute paths, no '..')");
    }
  } else {
    const std::string glob = YamlString(path, root, "scene_glob", false, "*");
    for (const auto& entry : fs::directory_iterator(manifest.root)) {
      if (!entry.is_directory()) continue;
      const std::string name = entry.path().filename().string();
      if (fnmatch(glob.c_str(), name.c_str(), 0) == 0) manifest.scenes.push_back(name);
    }
    std::sort(manifest.scenes.begin(), manifest.scenes.end());
    if (manifest.scenes.empty()) {
      throw DataError(path, LineLocation(YamlLine(root)),
                      "scene_glob '" + glob + "' matches no folder in " + manifest.root + " (" +
                          FolderListing(manifest.root) +
                          "; the glob picks which of its sub-folders are scenes)");
    }
  }
  ApplyExclusions(path, root, &manifest);
  return manifest;
}

}  // namespace xvc
