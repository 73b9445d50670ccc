cvml_test_executable(tools SOURCES test_cvml_split.cpp test_cvml_sample.cpp test_demo.cpp test_kill.cpp test_pinned_outputs.cpp
  test_common_cli.cpp LIBS cvml::data)
add_dependencies(cvml_tests_tools cvml-split cvml-sample cvml-synth cvml-stitch)
if(CVML_BUILD_TRAIN)
  add_dependencies(cvml_tests_tools cvml-train cvml-eval)
  target_compile_definitions(cvml_tests_tools PRIVATE CVML_TEST_TRAIN_TOOLS)
endif()
