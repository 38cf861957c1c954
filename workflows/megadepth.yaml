# MegaDepth: ball-occlusion visibility of the SfM points, IoU x angle score, greedy selection.
# Set MEGADEPTH (see data-manifests/megadepth.yaml) and XVC_WORK.
workflow: megadepth
workdir: ${XVC_WORK}/megadepth
catalogue: catalogue.sqlite
datasets: [../data-manifests/megadepth.yaml]
steps:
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
    args: {out: MegaDepth_crops}
  - stage: export
    args: {out: crops_release.txt}
  - stage: report
    args: {out: report.html}
