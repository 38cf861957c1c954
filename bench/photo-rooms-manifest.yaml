# The rooms bench/photo-rooms.yaml renders (tiled with the bundled real photos).
name: photo-rooms
kind: arkitscenes
root: ${XVC_WORK}/photo-rooms/raw/Training
scenes: ["44000001", "44000002"]
