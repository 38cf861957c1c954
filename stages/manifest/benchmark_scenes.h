#pragma once
// Scenes that public benchmarks test on, per dataset kind. Pairs mined from them leak test images
// into pre-training: users found MegaDepth-1500's two scenes inside CroCo v2's released MegaDepth
// crops (naver/croco issue 34). xvc never mines a listed scene unless a manifest says
// `exclude_benchmarks: false`; a manifest's `exclude_scenes` adds its own.

#include <string>
#include <vector>

namespace xvc {

struct BenchmarkScene {
  const char* kind;       // the dataset kind whose scene names these are
  const char* scene;      // the scene folder name
  const char* benchmark;  // what tests on it
  const char* source;     // where the split is published
};

// MegaDepth-1500: the relative-pose test set of LoFTR (Sun et al., CVPR 2021), 1,500 pairs of
// scenes 0015 and 0022 (LoFTR's assets/megadepth_test_1500_scene_info: 0015_0.1_0.3,
// 0015_0.3_0.5, 0022_0.1_0.3, 0022_0.3_0.5, 0022_0.5_0.7), which DKM, RoMa, LightGlue and most
// matchers since report on.
inline const std::vector<BenchmarkScene>& KnownBenchmarkScenes() {
  static const std::vector<BenchmarkScene> kScenes = {
      {"megadepth", "0015", "MegaDepth-1500", "LoFTR (CVPR 2021), megadepth_test_1500_scene_info"},
      {"megadepth", "0022", "MegaDepth-1500", "LoFTR (CVPR 2021), megadepth_test_1500_scene_info"},
  };
  return kScenes;
}

// The benchmark a scene of this kind is the test scene of, or nullptr. `scene` may be a unit name
// ("0015/1"): its first path component is compared.
inline const BenchmarkScene* BenchmarkSceneOf(const std::string& kind, const std::string& scene) {
  const std::string folder = scene.substr(0, scene.find('/'));
  for (const BenchmarkScene& known : KnownBenchmarkScenes())
    if (kind == known.kind && folder == known.scene) return &known;
  return nullptr;
}

}  // namespace xvc
