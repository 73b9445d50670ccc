# The only folder that includes LibTorch headers (slow to compile; rebuildable against any LibTorch,
# e.g. a CUDA build through CMAKE_PREFIX_PATH).
cvml_library(train train TORCH SOURCES src/metrics.cpp src/torch_batch.cpp src/model.cpp src/losses.cpp)
target_link_libraries(cvml_train PUBLIC cvml::data cvml::loader ${TORCH_LIBRARIES} PRIVATE ${CMAKE_DL_LIBS})
