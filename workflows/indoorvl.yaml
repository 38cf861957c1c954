# IndoorVL (kapture): frustum-intersection overlap, x0.8 for two images of the same capture session.
# Set INDOORVL (see data-manifests/indoorvl.yaml) and XVC_WORK.
workflow: indoorvl
workdir: ${XVC_WORK}/indoorvl
catalogue: catalogue.sqlite
datasets: [../data-manifests/indoorvl.yaml]
steps:
  - stage: ingest
    args: {session-gap-s: 600}
  - stage: visibility
    args: {model: frustum, frustum-far-m: 50, frustum-samples: 2000}
  - stage: overlap
    args: {min-iou: 0.05, same-session-factor: 0.8}
  - stage: select
    args: {min-score: 0.1, suppress-iou: 0.75}
  - stage: crops
  - stage: extract
    args: {out: IndoorVL_crops}
  - stage: export
    args: {out: crops_release.txt}
  - stage: report
    args: {out: report.html}
