# ARKitScenes raw (https://github.com/apple/ARKitScenes, DATA.md), downloaded with
#   python download_data.py raw --split Training --video_id_csv raw/raw_train_val_splits.csv \
#     --download_dir $ARKITSCENES --raw_dataset_assets mesh lowres_wide.traj vga_wide vga_wide_intrinsics
# Set ARKITSCENES to the download folder. Videos without mesh or traj (24 of them) fail alone at ingest.
name: arkitscenes
kind: arkitscenes
root: ${ARKITSCENES}/raw/Training
scene_glob: "*"
