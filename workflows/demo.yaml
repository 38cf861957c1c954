# The main job on the bundled sample: ./scripts/demo runs this with xvc-run.
# Renders three ARKitScenes-format rooms, then mines pairs and crops: ingest -> visibility -> overlap -> select
# -> crops -> extract (naver/croco layout in crops/) -> export (crops_release.txt) -> train (a short CroCo v2
# pre-training of the tiny preset on those crops) -> CroCo-Stereo: rendered stereo pairs with exact disparity, a
# short fine-tune from the pre-trained model, evaluated on the real Middlebury and ETH3D pairs bundled with the
# tests -> report (with both training runs and the stereo figures and gallery).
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
  - stage: render
    name: render-stereo
    args:
      layout: stereo
      root: rendered-stereo
      scenes: ["1", "2", "3", "4"]
      frames: 12
      width: 448
      height: 320
      baseline-m: 0.15
      texture-scale: 0.5
  - stage: finetune
    args:
      data: [rendered:rendered-stereo]
      init: train/croco-tiny-state_dict.pt
      run-dir: finetune
      tile: 128x256
      head-features: 32
      head-layers: [16, 32, 64, 128]
      batch-size: 4
      steps: 150
      lr: 3e-4
      log-every: 50
  - stage: evaluate
    name: evaluate-middlebury
    args:
      benchmark: middlebury
      root: ../tests/fixtures/stereo/Middlebury
      weights: finetune/croco-stereo-tiny-state_dict.pt
      overlap: 0.5
      out: eval/middlebury
  - stage: evaluate
    name: evaluate-eth3d
    args:
      benchmark: eth3d
      root: ../tests/fixtures/stereo/ETH3D
      weights: finetune/croco-stereo-tiny-state_dict.pt
      overlap: 0.5
      out: eval/eth3d
  - stage: report
    args:
      out: report.html
      train-run: [train, finetune]
      evaluation: [eval/middlebury, eval/eth3d]
