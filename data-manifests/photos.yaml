# The dataset workflows/photos.yaml makes with xvc-sfm from the photos in $PHOTOS (MegaDepth's SfM layout: one scene,
# 0001, with images/ and sparse/manhattan/<k>/).
name: photos
kind: megadepth
description: your photos, reconstructed by COLMAP
root: ${XVC_WORK}/photos/dataset
scenes: ["0001"]
