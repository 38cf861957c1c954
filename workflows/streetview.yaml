# 3D Street View: a pseudo point cloud of 7 x 11 balls on a 10 x 6 m grid per target building, ball-occlusion
# visibility within 60 m of each camera (kd-tree), IoU x angle score, greedy selection, crops by image matching.
# Set STREETVIEW (see data-manifests/streetview.yaml) and XVC_WORK.
workflow: streetview
workdir: ${XVC_WORK}/streetview
catalogue: catalogue.sqlite
datasets: [../data-manifests/streetview.yaml]
steps:
  - stage: ingest
    args: {streetview-fov-deg: 60}
  - stage: visibility
    args: {model: pseudo, pseudo-ball-radius-m: 0.5, pseudo-max-distance-m: 60}
  - stage: overlap
    args: {min-iou: 0.05, max-camera-distance: 120}  # kd-tree candidates; complete for pseudo-max-distance-m 60
  - stage: select
    args: {min-score: 0.1, suppress-iou: 0.75}
  - stage: crops
    args: {source: matching}
  - stage: extract
    args: {out: 3DStreetView_crops}
  - stage: export
    args: {out: crops_release.txt}
  - stage: report
    args: {out: report.html}
