# NAVER LABS IndoorVL in kapture (kapture_download_dataset.py install "HyundaiDepartmentStore_*" "GangnamStation_*").
# Each mapping kapture (sensors/, reconstruction/) is one scene; point INDOORVL at a folder holding them, e.g.
#   $INDOORVL/GangnamStation_B2_mapping -> GangnamStation/B2/release/mapping
name: indoorvl
kind: kapture
root: ${INDOORVL}
scene_glob: "*"
