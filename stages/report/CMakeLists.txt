xvc_add_library(NAME report
  SRCS
    evaluation.cc
    html_util.cc
    report.cc
  DEPS xvc::framework xvc::manifest xvc::benchmarks)
