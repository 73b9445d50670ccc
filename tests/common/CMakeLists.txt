cvml_test_executable(common SOURCES
  test_prng.cpp test_atomic_output.cpp test_text.cpp test_progress.cpp test_error.cpp test_parallel.cpp test_csv.cpp test_enum_names.cpp
  test_report.cpp
  LIBS cvml::common)
target_compile_definitions(cvml_tests_common PRIVATE CVML_EXPECTED_VERSION="${PROJECT_VERSION}")
