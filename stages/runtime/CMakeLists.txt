xvc_add_library(NAME runtime
  SRCS
    catalogue.cc
    crops_release_stage.cc
    crops_stage.cc
    extract_stage.cc
    ingest_stage.cc
    manifest.cc
    merge.cc
    npz.cc
    pair_exports.cc
    pairs_stages.cc
    render_stage.cc
    report.cc
    sfm_ingest.cc
    scene_tracks.cc
    sfm_stage.cc
    sqlite.cc
    stage.cc
    version.cc
    visibility_stage.cc
    workflow.cc
    yaml_util.cc
  DEPS xvc::geometry xvc::pairing xvc::cropping SQLite::SQLite3 spdlog::spdlog yaml-cpp nlohmann_json::nlohmann_json CLI11::CLI11 TBB::tbb ZLIB::ZLIB)
target_compile_definitions(xvc_runtime PUBLIC SPDLOG_ACTIVE_LEVEL=SPDLOG_LEVEL_DEBUG)
target_compile_definitions(xvc_runtime PRIVATE XVC_COLMAP_PROGRAM="${XVC_COLMAP_EXECUTABLE}")
# Only this file sees the version, so that a version bump rebuilds one file.
set_source_files_properties(version.cc PROPERTIES COMPILE_DEFINITIONS XVC_VERSION="${PROJECT_VERSION}")
