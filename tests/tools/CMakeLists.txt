cvml_test_executable(tools SOURCES test_cvml_split.cpp LIBS cvml::common)
add_dependencies(cvml_tests_tools cvml-split)
