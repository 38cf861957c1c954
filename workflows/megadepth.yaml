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
    args: {min-score: 0.1, suppress-iou: 0.75}
  - stage: crops
  - stage: extract
    args: {out: MegaDepth_crops}
  - stage: export
    args: {out: crops_release.txt}
  - stage: report
    args: {out: report.html}
