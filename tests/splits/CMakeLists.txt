cvml_test_executable(splits SOURCES test_numpy_random.cpp test_vigor_split.cpp test_robotcar_split.cpp
  LIBS cvml::splits)
add_dependencies(cvml_tests_splits cvml-synth)
