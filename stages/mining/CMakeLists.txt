xvc_add_library(NAME mining
  SRCS
    crops_stage.cc
    extract_stage.cc
    ingest_stage.cc
    pairs_stages.cc
    render_stage.cc
    scene_tracks.cc
    sfm_ingest.cc
    sfm_stage.cc
    visibility_stage.cc
  DEPS xvc::framework xvc::manifest xvc::geometry xvc::pairing xvc::cropping xvc::benchmarks TBB::tbb)
target_compile_definitions(xvc_mining PRIVATE XVC_COLMAP_PROGRAM="${XVC_COLMAP_EXECUTABLE}"
                                              XVC_COLMAP_VERSION="${XVC_COLMAP_VERSION}")
