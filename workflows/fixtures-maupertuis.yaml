# Runs in CI (tests/stages/fixtures_test.cc) on the bundled maupertuis sample, as a COLMAP model (MegaDepth path:
# ball occlusion) and as its kapture twin (IndoorVL path: frustum intersection, x0.8 within a session), from
# ingest to extracted crops and a report. Set XVC_WORK to a scratch folder.
workflow: fixtures-maupertuis
workdir: ${XVC_WORK}/fixtures-maupertuis
catalogue: catalogue.sqlite
datasets: [../data-manifests/fixture-maupertuis-colmap.yaml, ../data-manifests/fixture-maupertuis-kapture.yaml]
steps:
  - stage: ingest
  - stage: visibility
    args: {frustum-far-m: 20}  # SfM units, not metres: 20 reaches across the room
  - stage: overlap
    args: {min-iou: 0.05}
  - stage: select
    args: {min-score: 0.05, suppress-iou: 0.75}
  - stage: crops
  - stage: extract
    args: {out: crops}
  - stage: export
    args: {out: crops_release.txt, dataset: maupertuis-colmap}
  - stage: report
    args: {out: report.html}
