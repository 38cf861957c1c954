# The pre-training corpus of the pre-training ablation (bench/pretraining-ablation runs it, once per arm; see
# docs/benchmarks.md): procedural rooms rendered in ARKitScenes' raw layout plus the bundled real photos
# (Sacre-Coeur, MegaDepth layout; maupertuis, COLMAP model), mined to extracted 256x256 crop pairs. Both arms run
# this same file; only the selection differs:
#   XVC_SELECTION=greedy  the paper's rule (score, greedy diverse selection);
#   XVC_SELECTION=random  as many pairs per scene, drawn at random among the candidates (IoU >= 0.05), each image
#                         at most once, crops cut the same way.
# XVC_WORK: a scratch folder (the rooms are rendered once, into $XVC_WORK/pretraining-ablation/rooms, for both
# arms); XVC_ABLATION_FRAMES: frames per room (the ablation uses 200; its test fewer).
workflow: pretraining-ablation-corpus
workdir: ${XVC_WORK}/pretraining-ablation/corpus-${XVC_SELECTION}
catalogue: catalogue.sqlite
datasets: [../data-manifests/ablation-rooms.yaml, ../data-manifests/fixture-sacre-coeur.yaml,
           ../data-manifests/fixture-maupertuis-colmap.yaml]
steps:
  - stage: render
    args:
      root: ../rooms/Training
      scenes: ["43000001", "43000002", "43000003", "43000004", "43000005", "43000006", "43000007", "43000008",
                "43000009", "43000010", "43000011", "43000012", "43000013", "43000014", "43000015", "43000016",
                "43000017", "43000018", "43000019", "43000020", "43000021", "43000022", "43000023", "43000024",
                "43000025", "43000026", "43000027", "43000028", "43000029", "43000030", "43000031", "43000032",
                "43000033", "43000034", "43000035", "43000036", "43000037", "43000038", "43000039", "43000040",
                "43000041", "43000042", "43000043", "43000044", "43000045", "43000046", "43000047", "43000048"]
      frames: ${XVC_ABLATION_FRAMES}
      fps: 10
      cell-m: 0.05
  - stage: ingest
    args: {frames-asset: vga_wide, subsampling: motion}
  - stage: visibility
    # mesh for the rooms, balls for the photos (settings of workflows/megadepth.yaml)
    args: {ball-radius-nn: 2.0, ball-margin-radii: 2.0}
  - stage: overlap
    args: {min-iou: 0.05}
  - stage: select
    args: {strategy: "${XVC_SELECTION}", random-seed: 1, min-score: 0.1, suppress-iou: 0.75, min-shared-tracks: 30}
  - stage: crops
  - stage: extract
    args: {out: crops}
