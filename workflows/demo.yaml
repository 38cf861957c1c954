# The main job on the bundled sample: ./scripts/demo runs this with xvc-run.
# Renders three ARKitScenes-format rooms, then mines pairs and crops: ingest -> visibility -> overlap -> select
# -> crops -> extract (naver/croco layout in crops/) -> export (crops_release.txt) -> train (a short CroCo v2
# pre-training of the tiny preset on those crops) -> report (with the training's loss curve and completion figure).
workflow: demo
description: Procedural rooms in the ARKitScenes raw layout, mined end to end.
workdir: ../demo-output
catalogue: catalogue.sqlite
datasets: [../data-manifests/demo-rendered.yaml]
steps:
  - stage: render
    args:
      root: arkitscenes/raw/Training
      scenes: ["42000001", "42000002", "42000003"]
      frames: 120
      fps: 10
      cell-m: 0.05
  - stage: ingest
    args:
      frames-asset: vga_wide
      subsampling: motion
  - stage: visibility
  - stage: overlap
    args:
      min-iou: 0.05
  - stage: select
    args:
      min-score: 0.1
      suppress-iou: 0.75
  - stage: crops
  - stage: extract
    args:
      out: crops
  - stage: export
    args:
      out: crops_release.txt
  - stage: train
    args:
      run-dir: train
      preset: tiny
      steps: 40
      batch-size: 4
      base-lr: 0.064
      warmup-steps: 5
      checkpoint-every: 20
      log-every: 10
  - stage: report
    args:
      out: report.html
      train-run: [train]
