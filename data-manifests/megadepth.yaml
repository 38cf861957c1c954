# MegaDepth SfM models (MegaDepth_SfM_v1.tar.xz, the distorted original photos CroCo v2 cropped from), laid out as
#   $MEGADEPTH/MegaDepth_v1_SfM/<scene>/{images/, sparse/manhattan/<k>/{cameras,images,points3D}.txt}
# Each sub-model <scene>/<k> becomes one scene (work unit).
name: megadepth
kind: megadepth
root: ${MEGADEPTH}/MegaDepth_v1_SfM
scene_glob: "[0-9][0-9][0-9][0-9]"
# MegaDepth-1500's test scenes (0015, 0022) are left out automatically (docs/stages.md, "Benchmark test scenes are
# never mined"); list your own evaluation scenes here too:
# exclude_scenes: ["0008"]
