# Benchmarks: executables printing machine-readable figures; never run as tests.
add_executable(cvml-bench-synth synth_render.cpp)
target_link_libraries(cvml-bench-synth PRIVATE cvml::synth)
cvml_configure_target(cvml-bench-synth)
