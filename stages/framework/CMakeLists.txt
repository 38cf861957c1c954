xvc_add_library(NAME framework
  SRCS
    stage.cc
  DEPS xvc::catalogue spdlog::spdlog CLI11::CLI11 nlohmann_json::nlohmann_json TBB::tbb)
target_compile_definitions(xvc_framework PUBLIC SPDLOG_ACTIVE_LEVEL=SPDLOG_LEVEL_DEBUG)
