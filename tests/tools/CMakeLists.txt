cvml_test_executable(tools SOURCES test_cvml_split.cpp test_cvml_sample.cpp LIBS cvml::data)
add_dependencies(cvml_tests_tools cvml-split cvml-sample cvml-synth)
