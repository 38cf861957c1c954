# Runs in CI (tests/stages/real_photos_test.cc) on the bundled Sacre-Coeur photos with workflows/megadepth.yaml's
# settings, from ingest to extracted crops, crops_release.txt and a report. Set XVC_WORK to a scratch folder.
workflow: fixtures-sacre-coeur
workdir: ${XVC_WORK}/fixtures-sacre-coeur
catalogue: catalogue.sqlite
datasets: [../data-manifests/fixture-sacre-coeur.yaml]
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
    args: {out: crops}
  - stage: export
    args: {out: crops_release.txt}
  - stage: report
    args: {out: report.html}
