cmake_minimum_required(VERSION 3.25)
# C is enabled because PCL's VTK targets reference MPI::MPI_C (see docs/architecture.md, "Build").
project(xvc VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(XVC_ASAN_ENABLED "Build with AddressSanitizer and UndefinedBehaviorSanitizer (scripts/test-sanitizers)" OFF)
option(XVC_NATIVE_ENABLED "Build with -march=native (Embree packet code benefits)" ON)
option(XVC_BUILD_BENCH "Build the benchmarks in bench/" ON)

list(APPEND CMAKE_MODULE_PATH ${PROJECT_SOURCE_DIR}/cmake)
include(XvcHelpers)

set(XVC_WARNINGS -Wall -Wextra -Wno-unused-parameter)
if(XVC_NATIVE_ENABLED)
  add_compile_options(-march=native)
endif()
if(XVC_ASAN_ENABLED)
  # Undefined behaviour stops the program (no recovery), so a test that triggers it fails.
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=undefined
                      -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

# ---- Dependencies: all from Debian bookworm (./scripts/setup installs them) ----
find_package(Eigen3 3.3 QUIET NO_MODULE)
xvc_require(Eigen3_FOUND "Eigen 3" libeigen3-dev)
find_package(embree 3 QUIET)
xvc_require(embree_FOUND "Embree 3" libembree-dev)
find_package(TBB QUIET)
xvc_require(TBB_FOUND "oneTBB" libtbb-dev)
find_package(OpenCV QUIET COMPONENTS core imgproc imgcodecs features2d calib3d)
xvc_require(OpenCV_FOUND "OpenCV" libopencv-dev)
find_package(Ceres QUIET)
xvc_require(Ceres_FOUND "Ceres Solver" libceres-dev)
find_package(SQLite3 QUIET)
xvc_require(SQLite3_FOUND "SQLite 3" libsqlite3-dev)
find_package(spdlog QUIET)
xvc_require(spdlog_FOUND "spdlog" libspdlog-dev)
find_package(yaml-cpp QUIET)
xvc_require(yaml-cpp_FOUND "yaml-cpp" libyaml-cpp-dev)
find_package(nlohmann_json 3 QUIET)
xvc_require(nlohmann_json_FOUND "nlohmann-json" nlohmann-json3-dev)
find_package(CLI11 QUIET)
xvc_require(CLI11_FOUND "CLI11" libcli11-dev)
find_package(ZLIB QUIET)
xvc_require(ZLIB_FOUND "zlib (CRC-32 of the .npz exports)" zlib1g-dev)
# libjpeg-turbo and libpng directly for xvc-extract's decoding and encoding (OpenCV's imgcodecs
# loads GDAL and ~140 shared libraries at start-up), BGR rows without conversion copies.
find_package(JPEG QUIET)
xvc_require(JPEG_FOUND "libjpeg-turbo" libjpeg62-turbo-dev)
find_package(PNG QUIET)
xvc_require(PNG_FOUND "libpng" libpng-dev)
# PCL's common/kdtree/search components need neither VTK nor MPI.
find_package(PCL 1.12 QUIET COMPONENTS common kdtree search)
xvc_require(PCL_FOUND "PCL" libpcl-dev)
find_package(Torch QUIET)
xvc_require(Torch_FOUND "LibTorch" libtorch-dev)
# Data-parallel training includes c10d's ProcessGroupGloo.hpp, which includes Gloo's headers; Debian's
# libtorch-dev does not depend on libgloo-dev.
find_path(XVC_GLOO_INCLUDE_DIR gloo/config.h)
xvc_require(XVC_GLOO_INCLUDE_DIR "Gloo's headers (for c10d's ProcessGroupGloo)" libgloo-dev)
find_package(GTest QUIET)
xvc_require(GTest_FOUND "GoogleTest" libgtest-dev)
find_program(XVC_COLMAP_EXECUTABLE colmap)
xvc_require(XVC_COLMAP_EXECUTABLE "The colmap program" colmap)
# Its version, for xvc-sfm's provenance record ("COLMAP 3.8" on bookworm).
execute_process(COMMAND ${CMAKE_COMMAND} -E env QT_QPA_PLATFORM=offscreen ${XVC_COLMAP_EXECUTABLE} -h
                OUTPUT_VARIABLE XVC_COLMAP_HELP ERROR_QUIET TIMEOUT 20)
string(REGEX MATCH "COLMAP [0-9][0-9.]*" XVC_COLMAP_VERSION "${XVC_COLMAP_HELP}")
if(NOT XVC_COLMAP_VERSION)
  set(XVC_COLMAP_VERSION "unknown")
endif()

# ---- Libraries, in layer order: geometry -> pairing -> cropping -> stages/*; training beside ----
add_subdirectory(geometry)
add_subdirectory(pairing)
add_subdirectory(cropping)
add_subdirectory(stages)
add_subdirectory(training)

enable_testing()
add_subdirectory(tests)
if(XVC_BUILD_BENCH)
  add_subdirectory(bench)
endif()
