cvml_test_executable(data SOURCES test_npy.cpp test_robotcar.cpp test_vigor.cpp test_synth.cpp
  LIBS cvml::synth)
add_dependencies(cvml_tests_data cvml-synth)
