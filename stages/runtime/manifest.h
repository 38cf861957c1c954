#pragma once
// Dataset manifests (data-manifests/*.yaml): which dataset, of which kind, where, and which scenes.
//
//   name: arkitscenes-demo        # unique dataset name in the catalogue
//   kind: arkitscenes             # arkitscenes (more kinds come with their readers)
//   root: ${ARKITSCENES}/raw/Training   # ${ENV} expanded; relative paths are relative to this file
//   scenes: [41069021, 41069025]  # either an explicit list ...
//   scene_glob: "4*"              # ... or a glob over the root's sub-folders (default "*")
//   description: free text

#include <string>
#include <vector>

namespace xvc {

struct DatasetManifest {
  std::string path;  // the manifest file
  std::string name;
  std::string kind;
  std::string root;                 // absolute
  std::vector<std::string> scenes;  // resolved list, sorted (glob) or as given (list)
  std::string description;
};

// Reads and validates a manifest; lists the scenes (the glob is expanded against the root). Throws
// DataError naming the file, line and key: unknown keys, wrong types, an unknown kind, a root that
// does not exist, both `scenes` and `scene_glob`, or a glob matching nothing.
DatasetManifest ReadManifest(const std::string& path);

}  // namespace xvc
