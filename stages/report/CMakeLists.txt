xvc_add_library(NAME report
  SRCS
    report.cc
  DEPS xvc::framework xvc::manifest)
