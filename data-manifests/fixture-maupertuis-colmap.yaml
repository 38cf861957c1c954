# Bundled fixture (naver/kapture's "maupertuis" sample, BSD-3, tests/fixtures/kapture/LICENSE): four photos of a
# room with the COLMAP text model kapture exported (colmap/{images, reconstruction}). Runs in CI.
name: maupertuis-colmap
kind: colmap
description: kapture's maupertuis sample as a COLMAP model (ball-occlusion visibility of its SfM points).
root: ../tests/fixtures/kapture/samples/maupertuis
scenes: [colmap]
