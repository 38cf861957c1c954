# Runs in CI (tests/stages/fixtures_test.cc) on kapture's berlin and m1x samples: the kapture reader's rigs and ids
# with spaces through frustum visibility, overlap, selection and the report. m1x's images are 0-byte placeholders,
# hence no image checks and no crops. Set XVC_WORK to a scratch folder.
workflow: fixtures-kapture-layouts
workdir: ${XVC_WORK}/fixtures-kapture-layouts
catalogue: catalogue.sqlite
datasets: [../data-manifests/fixture-kapture-layouts.yaml]
steps:
  - stage: ingest
    args: {no-check-images: true}
  - stage: visibility
    args: {model: frustum, frustum-far-m: 20}
  - stage: overlap
    args: {min-iou: 0.05}
  - stage: select
    args: {min-score: 0.05, suppress-iou: 0.75}
  - stage: report
    args: {out: report.html}
