xvc_add_library(NAME manifest
  SRCS
    manifest.cc
    yaml_util.cc
  DEPS xvc::geometry yaml-cpp)
