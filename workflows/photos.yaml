# Your own photos, one command: COLMAP structure from motion (xvc-sfm, CPU) into MegaDepth's layout, then
# pairs, crops, a report and a short CroCo v2 training of the tiny preset on the crops.
#   PHOTOS=~/photos XVC_WORK=/tmp/xvc build/bin/xvc-run workflows/photos.yaml
# Writes $XVC_WORK/photos/{dataset/0001/, catalogue.sqlite, crops/, report.html, train/}; rerun to resume. When COLMAP
# finds no initial pair, xvc-sfm says which of its options to try: add them under the sfm step's args, e.g.
#   colmap-option: ["mapper:--Mapper.init_max_forward_motion=1", "mapper:--Mapper.init_min_tri_angle=2"]
workflow: photos
description: A folder of photos mined end to end (SfM, ball-occlusion visibility, crops) and a short training.
workdir: ${XVC_WORK}/photos
catalogue: catalogue.sqlite
datasets: [../data-manifests/photos.yaml]
steps:
  - stage: sfm
    args: {images: "${PHOTOS}", root: dataset, scene: "0001"}
  - stage: ingest
  - stage: visibility
    args: {model: balls, ball-radius-nn: 2.0, ball-margin-radii: 2.0}
  - stage: overlap
    args: {min-iou: 0.05}
  - stage: select
    # Not in the paper's rule: a pair whose photos share fewer than 30 SfM tracks is never picked (the ball
    # IoU overstates sparse web-photo models; such pairs rarely pass the crop stage's own 30-verified gate).
    # min-shared-tracks: 0 gives the paper's rule (docs/stages.md, xvc-select).
    args: {min-score: 0.1, suppress-iou: 0.75, min-shared-tracks: 30}
  - stage: crops
  - stage: extract
    args: {out: crops}
  - stage: train
    args: {run-dir: train, preset: tiny, steps: 20, batch-size: 4, base-lr: 0.064, warmup-steps: 5,
           checkpoint-every: 10, log-every: 5}
  - stage: report
    args: {out: report.html, train-run: [train]}
