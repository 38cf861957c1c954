# Helpers that keep every target of the project declared the same way (see docs/architecture.md).

# xvc_add_library(NAME <name> SRCS <sources...> DEPS <targets...>)
# Declares the library xvc_<name> with the alias xvc::<name>; includes are rooted at the repository.
function(xvc_add_library)
  cmake_parse_arguments(ARG "" "NAME" "SRCS;DEPS" ${ARGN})
  add_library(xvc_${ARG_NAME} STATIC ${ARG_SRCS})
  add_library(xvc::${ARG_NAME} ALIAS xvc_${ARG_NAME})
  target_include_directories(xvc_${ARG_NAME} PUBLIC ${PROJECT_SOURCE_DIR})
  target_link_libraries(xvc_${ARG_NAME} PUBLIC ${ARG_DEPS})
  target_compile_options(xvc_${ARG_NAME} PRIVATE ${XVC_WARNINGS})
endfunction()

# xvc_add_stage(NAME <stage> SRC <main.cc> DEPS <targets...>)
# One binary per stage, build/bin/xvc-<stage>.
function(xvc_add_stage)
  cmake_parse_arguments(ARG "" "NAME;SRC" "DEPS" ${ARGN})
  add_executable(xvc-${ARG_NAME} ${ARG_SRC})
  target_link_libraries(xvc-${ARG_NAME} PRIVATE ${ARG_DEPS})
  target_compile_options(xvc-${ARG_NAME} PRIVATE ${XVC_WARNINGS})
  set_target_properties(xvc-${ARG_NAME} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
endfunction()

# xvc_add_test(NAME <folder/name_test> SRCS <sources...> DEPS <targets...> [LABELS ...] [TIMEOUT s])
# The ctest name mirrors the source tree: `ctest -R geometry/` runs one layer.
function(xvc_add_test)
  cmake_parse_arguments(ARG "" "NAME;TIMEOUT" "SRCS;DEPS;LABELS" ${ARGN})
  string(REPLACE "/" "_" target ${ARG_NAME})
  add_executable(${target} ${ARG_SRCS})
  target_link_libraries(${target} PRIVATE ${ARG_DEPS} xvc_test_main)
  target_compile_options(${target} PRIVATE ${XVC_WARNINGS})
  set_target_properties(${target} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/tests)
  add_test(NAME ${ARG_NAME} COMMAND ${target})
  if(NOT ARG_TIMEOUT)
    set(ARG_TIMEOUT 300)
  endif()
  if(XVC_ASAN_ENABLED)
    # Sanitized code runs several times slower (the crop stage test took over 600 s under ASan + UBSan).
    math(EXPR ARG_TIMEOUT "${ARG_TIMEOUT} * 5")
  endif()
  set_tests_properties(${ARG_NAME} PROPERTIES TIMEOUT ${ARG_TIMEOUT}
    ENVIRONMENT "XVC_BIN_DIR=${PROJECT_BINARY_DIR}/bin;XVC_SOURCE_DIR=${PROJECT_SOURCE_DIR}")
  if(ARG_LABELS)
    set_tests_properties(${ARG_NAME} PROPERTIES LABELS "${ARG_LABELS}")
  endif()
endfunction()

# xvc_require(<found-var> <what> <debian package>): stop configuring with the package to install.
macro(xvc_require found what package)
  if(NOT ${found})
    message(FATAL_ERROR "xvc: ${what} not found. Install the Debian package: apt-get install -y ${package} "
                        "(or run ./scripts/setup, which installs every dependency).")
  endif()
endmacro()
