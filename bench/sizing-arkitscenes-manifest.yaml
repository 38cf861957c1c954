# The scene bench/sizing-arkitscenes.yaml renders.
name: sizing-arkitscenes
kind: arkitscenes
root: ${XVC_WORK}/sizing-arkitscenes/raw/Training
scenes: ["47000001"]
