xvc_add_library(NAME exports
  SRCS
    crops_release_stage.cc
    npz.cc
    pair_exports.cc
  DEPS xvc::framework xvc::cropping ZLIB::ZLIB)
