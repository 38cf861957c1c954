# The main job on the bundled sample: ./scripts/demo runs this with xvc-run.
# Renders three ARKitScenes-format rooms, then mines pairs: ingest -> visibility -> overlap -> select -> report.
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
  - stage: report
    args:
      out: report.html
