xvc_add_library(NAME cropping
  SRCS
    correspondence.cc
    crops.cc
    extract.cc
    resample.cc
    tracks.cc
  DEPS xvc::geometry JPEG::JPEG Ceres::ceres opencv_core opencv_imgproc opencv_imgcodecs opencv_features2d opencv_calib3d)
