#include "stages/runtime/manifest.h"

#include <fnmatch.h>

#include <algorithm>
#include <filesystem>

#include "stages/runtime/yaml_util.h"

namespace xvc {
namespace fs = std::filesystem;

DatasetManifest ReadManifest(const std::string& path) {
  const YAML::Node root = LoadYamlFile(path);
  CheckYamlKeys(path, root, {"name", "kind", "root", "scenes", "scene_glob", "description"},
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
  manifest.root = ResolvePath(path, YamlLine(root), YamlString(path, root, "root", true), base);
  if (!fs::is_directory(manifest.root)) {
    throw DataError(path, LineLocation(YamlLine(root["root"])),
                    "key 'root': folder '" + manifest.root + "' does not exist");
  }
  if (root["scenes"] && root["scene_glob"]) {
    throw DataError(path, LineLocation(YamlLine(root["scene_glob"])),
                    "give either 'scenes' or 'scene_glob', not both");
  }
  if (root["scenes"]) {
    manifest.scenes = YamlStringList(path, root, "scenes");
    if (manifest.scenes.empty())
      throw DataError(path, LineLocation(YamlLine(root["scenes"])), "key 'scenes': empty list");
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
                      "scene_glob '" + glob + "' matches no folder in " + manifest.root);
    }
  }
  return manifest;
}

}  // namespace xvc
