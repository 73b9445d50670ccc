cvml_library(data data SOURCES
  src/npy.cpp
  src/poses.cpp
  src/sampler.cpp
  src/sample_job.cpp
  src/robotcar.cpp
  src/vigor.cpp
  src/image_io.cpp)
target_link_libraries(cvml_data PUBLIC cvml::geo PRIVATE EXPAT::EXPAT xxhash opencv_core opencv_imgproc opencv_imgcodecs
                      PkgConfig::TURBOJPEG)
target_include_directories(cvml_data SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
add_subdirectory(synth)
add_subdirectory(loader)
