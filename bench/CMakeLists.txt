# Benchmarks: built with the project, run by hand; commands and figures in docs/benchmarks.md.
foreach(name visibility overlap select)
  add_executable(bench_${name} bench_${name}.cc)
  target_link_libraries(bench_${name} PRIVATE xvc::geometry xvc::pairing CLI11::CLI11 TBB::tbb)
  set_target_properties(bench_${name} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bench)
endforeach()
add_executable(bench_blas bench_blas.cc)
target_link_libraries(bench_blas PRIVATE xvc::training)
set_target_properties(bench_blas PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bench)
