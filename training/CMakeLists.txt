xvc_add_library(NAME training
  SRCS
    croco_model.cc
    torch_runtime.cc
    trainer.cc
  DEPS xvc::runtime ${TORCH_LIBRARIES} opencv_imgcodecs opencv_imgproc)
