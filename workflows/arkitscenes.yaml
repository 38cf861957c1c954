# ARKitScenes (raw) end to end; set ARKITSCENES (see data-manifests/arkitscenes.yaml) and XVC_WORK.
workflow: arkitscenes
workdir: ${XVC_WORK}/arkitscenes
catalogue: catalogue.sqlite
datasets: [../data-manifests/arkitscenes.yaml]
steps:
  - stage: ingest
    args: {frames-asset: vga_wide, subsampling: motion, min-translation-m: 0.1, min-rotation-deg: 10}
  - stage: visibility
  - stage: overlap
    args: {min-iou: 0.05}
  - stage: select
    args: {min-score: 0.1, suppress-iou: 0.75}
  - stage: crops
    args: {source: geometry}
  - stage: extract
    args: {out: ARKitScenes_crops}
  - stage: export
    args: {out: crops_release.txt}
  - stage: report
    args: {out: report.html}
