xvc_add_library(NAME training
  SRCS
    croco_model.cc
    torch_runtime.cc
  DEPS ${TORCH_LIBRARIES})
