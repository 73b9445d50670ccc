# The only folder that includes LibTorch headers (slow to compile; rebuildable against any LibTorch,
# e.g. a CUDA build through CMAKE_PREFIX_PATH).
find_package(tomlplusplus REQUIRED)
cvml_library(train train TORCH SOURCES
  src/metrics.cpp
  src/torch_batch.cpp
  src/model.cpp
  src/losses.cpp
  src/weights.cpp
  src/config.cpp
  src/trainer.cpp)
target_link_libraries(cvml_train PUBLIC cvml::data cvml::loader ${TORCH_LIBRARIES}
                      PRIVATE tomlplusplus::tomlplusplus ${CMAKE_DL_LIBS})
