xvc_add_library(NAME catalogue
  SRCS
    catalogue.cc
    merge.cc
    sqlite.cc
    version.cc
  DEPS xvc::geometry xvc::pairing xvc::cropping SQLite::SQLite3 nlohmann_json::nlohmann_json)
# Only this file sees the version, so that a version bump rebuilds one file.
set_source_files_properties(version.cc PROPERTIES COMPILE_DEFINITIONS XVC_VERSION="${PROJECT_VERSION}")
