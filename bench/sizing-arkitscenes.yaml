# Sizing: one ARKitScenes-like scene at a real scan's scale, mined as workflows/arkitscenes.yaml mines the
# real dataset. Run with bench/sizing bench/sizing-arkitscenes.yaml (docs/benchmarks.md, "Sizing").
# The scene: a procedural room (2 cm mesh cells, furniture) rendered along a 60 s scan at 20 fps (1,200
# vga_wide frames of 640x480 with depth); rendering is not part of a real dataset's cost.
workflow: sizing-arkitscenes
workdir: ${XVC_WORK}/sizing-arkitscenes
catalogue: catalogue.sqlite
datasets: [sizing-arkitscenes-manifest.yaml]
steps:
  - stage: render
    args: {root: raw/Training, scenes: ["47000001"], frames: 1200, fps: 20, cell-m: 0.02}
  - stage: ingest
    # Every 4th frame: 300 frames, close to the paper's ARKitScenes average (450,000 frames over 1,667 scenes,
    # 270 per scene).
    args: {frames-asset: vga_wide, subsampling: stride, stride: 4}
  - stage: visibility
  - stage: overlap
    args: {min-iou: 0.05}
  - stage: select
    args: {min-score: 0.1, suppress-iou: 0.75}
  - stage: crops
    args: {source: geometry}
  - stage: extract
    args: {out: crops}
  - stage: export
    args: {out: crops_release.txt}
