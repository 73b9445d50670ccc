cvml_test_executable(data SOURCES test_npy.cpp test_robotcar.cpp test_vigor.cpp LIBS cvml::data)
