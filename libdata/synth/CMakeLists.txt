# The synthetic world behind cvml-synth: data, so it lives in libdata/ as its own target.
cvml_library(synth synth SOURCES src/world.cpp src/render.cpp src/dataset.cpp)
target_link_libraries(cvml_synth PUBLIC cvml::data opencv_core opencv_imgproc opencv_imgcodecs)
target_include_directories(cvml_synth PUBLIC ${OpenCV_INCLUDE_DIRS})
