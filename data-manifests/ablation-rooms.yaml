# The rendered rooms of workflows/pretraining-ablation.yaml (its render step writes them under $XVC_WORK, in
# ARKitScenes' raw layout, once for both arms).
name: ablation-rooms
kind: arkitscenes
description: procedural rooms rendered with Embree for the pre-training ablation, with ground-truth depth and mesh.
root: ${XVC_WORK}/pretraining-ablation/rooms/Training
scene_glob: "43*"
