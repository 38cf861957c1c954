# Bundled fixture: ten real photos of the Sacre-Coeur (Paris) by different people and cameras, in MegaDepth's SfM
# layout with a COLMAP 3.8 model (tests/fixtures/real-photos/README.md: photos from YFCC100M as redistributed in the
# Image Matching Challenge 2021 data). Runs in CI (tests/stages/real_photos_test.cc).
name: sacre-coeur
kind: megadepth
description: ten real landmark photos with their SfM model (ball-occlusion visibility, tracks + matching crops).
root: ../tests/fixtures/real-photos/megadepth-layout
scenes: ["0001"]
