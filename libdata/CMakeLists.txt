cvml_library(data data SOURCES
  src/npy.cpp
  src/robotcar.cpp
  src/vigor.cpp)
target_link_libraries(cvml_data PUBLIC cvml::geo)
add_subdirectory(synth)
