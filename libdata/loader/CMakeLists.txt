# The multi-process shared-memory loader (plain C++; train/ holds its LibTorch adapter).
cvml_library(loader loader SOURCES src/loader.cpp src/datasets.cpp)
target_link_libraries(cvml_loader PUBLIC cvml::data PRIVATE opencv_core)
target_include_directories(cvml_loader SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
