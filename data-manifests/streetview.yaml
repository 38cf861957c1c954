# 3D Street View (Zamir et al., ECCV 2016): one folder per extracted tar of dataset_aligned/ or dataset_unaligned/,
#   $STREETVIEW/dataset_aligned/<DatasetID 4 digits>/<7 digits>_<7>_<7>_<7>.{jpg,txt}
# (a doubly nested <id>/<id>/ extraction is accepted). Each folder is one scene (work unit).
name: streetview-aligned
kind: streetview
root: ${STREETVIEW}/dataset_aligned
scene_glob: "[0-9][0-9][0-9][0-9]"
