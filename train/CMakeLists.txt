# The only folder that includes LibTorch headers (slow to compile; rebuildable against any LibTorch,
# e.g. a CUDA build through CMAKE_PREFIX_PATH).
cvml_library(train train TORCH SOURCES src/metrics.cpp)
target_link_libraries(cvml_train PUBLIC cvml::data ${TORCH_LIBRARIES})
