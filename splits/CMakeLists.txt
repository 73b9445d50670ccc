cvml_library(splits splits SOURCES
  src/numpy_random.cpp
  src/robotcar_split.cpp
  src/vigor_split.cpp)
target_link_libraries(cvml_splits PUBLIC cvml::data)
