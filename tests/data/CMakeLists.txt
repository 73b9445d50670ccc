cvml_test_executable(data SOURCES test_npy.cpp test_robotcar.cpp test_vigor.cpp test_synth.cpp test_sampler.cpp
  test_loader.cpp
  LIBS cvml::synth cvml::loader opencv_core opencv_imgproc opencv_imgcodecs)
add_dependencies(cvml_tests_data cvml-synth cvml-sample)
target_include_directories(cvml_tests_data PRIVATE ${GeographicLib_INCLUDE_DIRS})
target_link_libraries(cvml_tests_data PRIVATE ${GeographicLib_LIBRARIES})
