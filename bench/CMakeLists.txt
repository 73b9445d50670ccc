# Benchmarks: executables printing machine-readable figures; never run as tests.
add_executable(cvml-bench-synth synth_render.cpp)
target_link_libraries(cvml-bench-synth PRIVATE cvml::synth)
cvml_configure_target(cvml-bench-synth)
add_executable(cvml-bench-sample sample_bench.cpp)
target_link_libraries(cvml-bench-sample PRIVATE cvml::data opencv_core)
target_include_directories(cvml-bench-sample SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
cvml_configure_target(cvml-bench-sample)
