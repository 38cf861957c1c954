#pragma once
// Dataset manifests (data-manifests/*.yaml): which dataset, of which kind, where, and which scenes.
//
//   name: arkitscenes-demo        # unique dataset name in the catalogue
//   kind: arkitscenes             # arkitscenes (more kinds come with their readers)
//   root: ${ARKITSCENES}/raw/Training   # ${ENV} expanded; relative paths are relative to this file
//   scenes: [41069021, 41069025]  # either an explicit list ...
//   scene_glob: "4*"              # ... or a glob over the root's sub-folders (default "*")
//   scene_groups:                 # ... or (kapture) scenes made of several kapture roots, e.g. one
//     1F: [1F/mapping, 1F/test]   #     building's sessions captured months apart, paired across
//   exclude_scenes: ["0042"]      # never mined (with the known benchmark test scenes of the
//   exclude_benchmarks: true      # kind, stages/manifest/benchmark_scenes.h; false mines them)
//   description: free text

#include <map>
#include <string>
#include <vector>

namespace xvc {

struct DatasetManifest {
  std::string path;  // the manifest file
  std::string name;
  std::string kind;
  std::string root;                 // absolute
  std::vector<std::string> scenes;  // resolved list, sorted (glob) or as given (list)
  // kapture: scene name -> its kapture roots (relative to the root), for scenes given by
  // scene_groups; such a scene's images are those of every root, each root its own sessions.
  std::map<std::string, std::vector<std::string>> scene_groups;
  std::string description;
  // Scenes removed from `scenes` and why: "benchmark <name> (<source>)" or "excluded by the
  // manifest". They are never ingested; the catalogue keeps the list for the report.
  std::map<std::string, std::string> excluded;
};

// Reads and validates a manifest; lists the scenes (the glob is expanded against the root). Throws
// DataError naming the file, line and key: unknown keys, wrong types, an unknown kind, a root that
// does not exist, more than one of `scenes`, `scene_glob` and `scene_groups`, a glob matching
// nothing, scene_groups for a kind other than kapture, a group root that is not a kapture root, a
// scene or root that leaves the root.
DatasetManifest ReadManifest(const std::string& path);

// The manifest's root, absolute, without checking anything else (it need not exist). Throws
// DataError when the file or its `root` cannot be read.
std::string ManifestRoot(const std::string& path);

}  // namespace xvc
