# Bundled fixture: the same maupertuis scene in kapture format (the IndoorVL reader and frustum model). Its camera
# centres equal the COLMAP twin's (tests/geometry/kapture_test.cc). Runs in CI.
name: maupertuis-kapture
kind: kapture
description: kapture's maupertuis sample in kapture format (frustum-intersection overlap).
root: ../tests/fixtures/kapture/samples/maupertuis
scenes: [kapture]
