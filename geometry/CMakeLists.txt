xvc_add_library(NAME geometry
  SRCS
    arkitscenes.cc
    ball_visibility.cc
    camera_models.cc
    colmap.cc
    embree_scene.cc
    epipolar.cc
    error.cc
    file_util.cc
    frustum.cc
    image_check.cc
    kapture.cc
    mesh.cc
    model_check.cc
    pose.cc
    render.cc
    streetview.cc
    synthetic_room.cc
    visibility.cc
  DEPS Eigen3::Eigen embree TBB::tbb opencv_core opencv_imgproc opencv_imgcodecs ${PCL_LIBRARIES})
target_include_directories(xvc_geometry SYSTEM PUBLIC ${PCL_INCLUDE_DIRS})
target_compile_definitions(xvc_geometry PUBLIC ${PCL_DEFINITIONS})
# The per-vertex projection loop vectorises only when sqrt need not set errno (nothing there reads it).
set_source_files_properties(visibility.cc PROPERTIES COMPILE_OPTIONS -fno-math-errno)
