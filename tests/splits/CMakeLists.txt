cvml_test_executable(splits SOURCES test_numpy_random.cpp test_vigor_split.cpp LIBS cvml::splits)
