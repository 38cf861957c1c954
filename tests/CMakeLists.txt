add_library(xvc_test_main STATIC test_main.cc test_util.cc)
target_include_directories(xvc_test_main PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(xvc_test_main PUBLIC GTest::gtest spdlog::spdlog)

xvc_add_test(NAME geometry/arkitscenes_test SRCS geometry/arkitscenes_test.cc DEPS xvc::geometry)
xvc_add_test(NAME geometry/mesh_test SRCS geometry/mesh_test.cc DEPS xvc::geometry)
xvc_add_test(NAME geometry/visibility_test SRCS geometry/visibility_test.cc DEPS xvc::geometry xvc::pairing)
xvc_add_test(NAME pairing/overlap_test SRCS pairing/overlap_test.cc DEPS xvc::pairing)
xvc_add_test(NAME pairing/select_test SRCS pairing/select_test.cc DEPS xvc::pairing)
xvc_add_test(NAME pairing/view_tuples_test SRCS pairing/view_tuples_test.cc DEPS xvc::pairing)
# Every library includes only the layers below it (docs/architecture.md); the checker catches an upward include.
add_test(NAME layout/layers COMMAND ${PROJECT_SOURCE_DIR}/scripts/check-layers ${PROJECT_SOURCE_DIR})
add_test(NAME layout/layers_self_test COMMAND ${PROJECT_SOURCE_DIR}/scripts/check-layers --self-test)

# The libraries' own tests mirror stages/<library>/.
xvc_add_test(NAME stages/catalogue/catalogue_test SRCS stages/catalogue/catalogue_test.cc DEPS xvc::catalogue)
xvc_add_test(NAME stages/manifest/manifest_test SRCS stages/manifest/manifest_test.cc DEPS xvc::manifest)
xvc_add_test(NAME stages/framework/stage_test SRCS stages/framework/stage_test.cc DEPS xvc::framework)
xvc_add_test(NAME stages/workflow/workflow_test SRCS stages/workflow/workflow_test.cc DEPS xvc::workflow)
xvc_add_test(NAME stages/report/report_html_test SRCS stages/report/report_html_test.cc DEPS xvc::report)

# The end-to-end tests run the stage binaries as a user would (tests/stages/pipeline_util.h).
add_library(xvc_test_pipeline STATIC stages/pipeline_util.cc)
target_link_libraries(xvc_test_pipeline PUBLIC xvc::catalogue xvc_test_main)
target_compile_options(xvc_test_pipeline PRIVATE ${XVC_WARNINGS})
xvc_add_test(NAME stages/pipeline_test SRCS stages/pipeline_test.cc DEPS xvc_test_pipeline xvc::workflow TIMEOUT 600)
xvc_add_test(NAME stages/train_test SRCS stages/train_test.cc DEPS xvc_test_pipeline TIMEOUT 900)
xvc_add_test(NAME stages/streetview_test SRCS stages/streetview_test.cc DEPS xvc_test_pipeline)
xvc_add_test(NAME stages/sfm_test SRCS stages/sfm_test.cc DEPS xvc_test_pipeline xvc::mining TIMEOUT 600)
xvc_add_test(NAME stages/crops_test SRCS stages/crops_test.cc DEPS xvc_test_pipeline xvc::mining TIMEOUT 600)
xvc_add_test(NAME stages/fixtures_test SRCS stages/fixtures_test.cc DEPS xvc_test_pipeline xvc::mining TIMEOUT 600)
xvc_add_test(NAME stages/real_photos_test SRCS stages/real_photos_test.cc DEPS xvc_test_pipeline xvc::mining xvc::benchmarks TIMEOUT 900)
xvc_add_test(NAME stages/exports_test SRCS stages/exports_test.cc DEPS xvc_test_pipeline xvc::exports TIMEOUT 600)
xvc_add_test(NAME stages/report_test SRCS stages/report_test.cc DEPS xvc_test_pipeline TIMEOUT 600)
xvc_add_test(NAME stages/scale_test SRCS stages/scale_test.cc DEPS xvc_test_pipeline xvc::workflow TIMEOUT 900)
xvc_add_test(NAME stages/ablation_test SRCS stages/ablation_test.cc DEPS xvc_test_pipeline nlohmann_json::nlohmann_json TIMEOUT 900)
xvc_add_test(NAME stages/downstream_test SRCS stages/downstream_test.cc DEPS xvc_test_pipeline xvc::benchmarks opencv_imgproc TIMEOUT 900)
add_dependencies(stages_downstream_test xvc-render xvc-finetune xvc-evaluate)
# The end-to-end tests run the stage binaries: build them first.
add_dependencies(stages_pipeline_test xvc-ingest xvc-merge xvc-overlap xvc-render xvc-report xvc-run xvc-select xvc-visibility)
xvc_add_test(NAME training/benchmarks_test SRCS training/benchmarks_test.cc DEPS xvc::benchmarks xvc_test_pipeline nlohmann_json::nlohmann_json)
xvc_add_test(NAME training/croco_downstream_test SRCS training/croco_downstream_test.cc DEPS xvc::training xvc_test_pipeline nlohmann_json::nlohmann_json TIMEOUT 900)
add_dependencies(training_croco_downstream_test xvc-evaluate)
xvc_add_test(NAME training/torch_runtime_test SRCS training/torch_runtime_test.cc DEPS xvc::training)
xvc_add_test(NAME training/croco_model_test SRCS training/croco_model_test.cc DEPS xvc::training xvc_test_pipeline nlohmann_json::nlohmann_json)
xvc_add_test(NAME geometry/camera_models_test SRCS geometry/camera_models_test.cc DEPS xvc::geometry opencv_calib3d)
xvc_add_test(NAME geometry/colmap_test SRCS geometry/colmap_test.cc DEPS xvc::geometry xvc_test_pipeline)
xvc_add_test(NAME geometry/kapture_test SRCS geometry/kapture_test.cc DEPS xvc::geometry)
xvc_add_test(NAME geometry/ball_visibility_test SRCS geometry/ball_visibility_test.cc DEPS xvc::geometry)
xvc_add_test(NAME geometry/frustum_test SRCS geometry/frustum_test.cc DEPS xvc::geometry)
xvc_add_test(NAME cropping/crops_test SRCS cropping/crops_test.cc DEPS xvc::cropping)

# Fuzz targets for the binary parsers (libFuzzer needs clang and libclang-rt-14-dev), each run by ctest for a
# bounded number of inputs (fixed seed) with a seed corpus made from real files (scripts/fuzz).
option(XVC_FUZZ_ENABLED "Build the libFuzzer targets and run them on a bounded number of inputs in the tests" ON)
set(XVC_FUZZ_RUNS 40000 CACHE STRING "Inputs each fuzz target tries under ctest (fixed seed, so reproducible)")
find_program(XVC_CLANGXX clang++)
if(XVC_FUZZ_ENABLED)
  if(NOT XVC_CLANGXX)
    message(FATAL_ERROR "xvc: clang++ not found for the fuzz targets. apt-get install -y clang libclang-rt-14-dev, "
                        "or configure with -DXVC_FUZZ_ENABLED=OFF")
  endif()
  set(fuzz_common ${PROJECT_SOURCE_DIR}/geometry/error.cc ${PROJECT_SOURCE_DIR}/geometry/file_util.cc
                  ${PROJECT_SOURCE_DIR}/geometry/pose.cc)
  set(fuzz_colmap_binary_sources ${PROJECT_SOURCE_DIR}/geometry/colmap.cc ${PROJECT_SOURCE_DIR}/geometry/camera_models.cc)
  set(fuzz_ply_sources ${PROJECT_SOURCE_DIR}/geometry/mesh.cc)
  set(fuzz_image_check_sources ${PROJECT_SOURCE_DIR}/geometry/image_check.cc)
  foreach(target colmap_binary ply image_check)
    set(output ${PROJECT_BINARY_DIR}/tests/fuzz_${target})
    add_custom_command(
      OUTPUT ${output}
      COMMAND ${XVC_CLANGXX} -std=c++20 -O1 -g -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined
              -I${PROJECT_SOURCE_DIR} -isystem ${EIGEN3_INCLUDE_DIR} ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/${target}_fuzz.cc
              ${fuzz_${target}_sources} ${fuzz_common} -o ${output}
      DEPENDS fuzz/${target}_fuzz.cc ${fuzz_${target}_sources} ${fuzz_common}
      COMMENT "Building the libFuzzer target fuzz_${target} with clang")
    add_custom_target(fuzz_${target}_target ALL DEPENDS ${output})
    add_test(NAME fuzz/${target} COMMAND ${PROJECT_SOURCE_DIR}/scripts/fuzz ${target} ${XVC_FUZZ_RUNS} ${output})
    set_tests_properties(fuzz/${target} PROPERTIES TIMEOUT 300)
  endforeach()
endif()

# The tests that start a single-node Slurm (scripts/slurm-single-node) bind its fixed ports: never two at once.
set_tests_properties(stages/train_test stages/scale_test PROPERTIES RESOURCE_LOCK slurm)
