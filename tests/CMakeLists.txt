add_library(xvc_test_main STATIC test_main.cc test_util.cc)
target_include_directories(xvc_test_main PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(xvc_test_main PUBLIC GTest::gtest spdlog::spdlog)

xvc_add_test(NAME geometry/arkitscenes_test SRCS geometry/arkitscenes_test.cc DEPS xvc::geometry)
