add_subdirectory(runtime)

foreach(stage crops export extract import-crops ingest merge overlap render report run select sfm visibility)
  xvc_add_stage(NAME ${stage} SRC ${stage}.cc DEPS xvc::runtime)
endforeach()
xvc_add_stage(NAME train SRC train.cc DEPS xvc::runtime xvc::training)
xvc_add_stage(NAME infer SRC infer.cc DEPS xvc::runtime xvc::training)
