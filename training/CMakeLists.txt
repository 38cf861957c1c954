xvc_add_library(NAME training
  SRCS
    torch_runtime.cc
  DEPS ${TORCH_LIBRARIES})
