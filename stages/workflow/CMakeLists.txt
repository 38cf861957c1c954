xvc_add_library(NAME workflow
  SRCS
    workflow.cc
  DEPS xvc::framework xvc::manifest yaml-cpp)
