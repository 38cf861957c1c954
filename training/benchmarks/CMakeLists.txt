# The stereo and optical-flow benchmarks: file formats, on-disk layouts, metrics. No LibTorch.
xvc_add_library(NAME benchmarks
  SRCS
    formats.cc
    layouts.cc
    metrics.cc
  DEPS xvc::geometry opencv_core opencv_imgcodecs nlohmann_json::nlohmann_json)
