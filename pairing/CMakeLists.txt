xvc_add_library(NAME pairing
  SRCS
    overlap.cc
    select.cc
    stats.cc
    view_tuples.cc
  DEPS xvc::geometry TBB::tbb)
