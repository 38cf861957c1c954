# Crops from image matching on large frames of real photo texture, with exact ground truth: two procedural rooms
# tiled with the bundled real photos (Sacre-Coeur, maupertuis, Berlin Cathedral: 17 photos, each cut into distinct
# tiles, one per 0.6 m panel; xvc-render --photo-textures), rendered at 1920x1440 (ARKitScenes' wide size, above
# most MegaDepth photos) and mined as the ARKitScenes workflow mines, but with crops cut from SIFT matches
# (--source matching, what web photos get) and scored against the mesh (true share of each crop pair).
# docs/benchmarks.md has the figures and the query; RealPhotos.PhotoTexturedRoomsAtLargeSize runs it.
# Run from the repository: XVC_WORK=/tmp/w XVC_SOURCE_DIR=$PWD build/bin/xvc-run bench/photo-rooms.yaml
workflow: photo-rooms
workdir: ${XVC_WORK}/photo-rooms
catalogue: catalogue.sqlite
datasets: [photo-rooms-manifest.yaml]
steps:
  - stage: render
    args:
      root: raw/Training
      scenes: ["44000001", "44000002"]
      frames: 60
      fps: 10
      cell-m: 0.05
      width: 1920
      height: 1440
      no-lowres: true
      photo-textures: ["${XVC_SOURCE_DIR}/tests/fixtures/real-photos/megadepth-layout/0001/images",
                       "${XVC_SOURCE_DIR}/tests/fixtures/kapture/samples/maupertuis/colmap/images",
                       "${XVC_SOURCE_DIR}/tests/fixtures/kapture/samples/berlin/kapture/sensors/records_data"]
  - stage: ingest
    args: {frames-asset: vga_wide, subsampling: motion}
  - stage: visibility
  - stage: overlap
    args: {min-iou: 0.05}
  - stage: select
    args: {min-score: 0.1, suppress-iou: 0.75}
  - stage: crops
    args: {source: matching}
