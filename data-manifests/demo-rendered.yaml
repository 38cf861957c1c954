# The bundled sample: procedural rooms rendered by xvc-render (the demo workflow's first step) into the
# ARKitScenes raw layout under demo-output/. Relative paths are relative to this file.
name: arkitscenes-rendered-demo
kind: arkitscenes
description: Three procedural rooms rendered with Embree, with ground-truth depth and mesh.
root: ../demo-output/arkitscenes/raw/Training
scenes: ["42000001", "42000002", "42000003"]
