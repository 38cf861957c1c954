add_subdirectory(benchmarks)

xvc_add_library(NAME training
  SRCS
    cpu_kernels.cc
    croco_downstream.cc
    croco_model.cc
    downstream_inference.cc
    finetune.cc
    distributed.cc
    run_files.cc
    torch_file.cc
    torch_runtime.cc
    trainer.cc
  DEPS xvc::geometry xvc::benchmarks ${TORCH_LIBRARIES} opencv_imgcodecs opencv_imgproc spdlog::spdlog nlohmann_json::nlohmann_json)
# The kernels rely on loop vectorisation, which -O2 (RelWithDebInfo) leaves out. Without
# -fno-trapping-math GCC keeps the exp's float-to-int conversion and the clamps as branches, and
# GELU and the softmax's exp stay scalar (nothing here reads floating-point exception flags).
set_source_files_properties(cpu_kernels.cc PROPERTIES COMPILE_OPTIONS
  "-O3;-fopenmp-simd;-fno-trapping-math;-fno-math-errno")
# Debian's pthread OpenBLAS, which xvc's LibTorch programs load for themselves (torch_runtime.h).
set_source_files_properties(torch_runtime.cc PROPERTIES COMPILE_DEFINITIONS
  XVC_OPENBLAS_DIR="/usr/lib/${CMAKE_LIBRARY_ARCHITECTURE}/openblas-pthread")
