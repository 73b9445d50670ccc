# The only folder that includes LibTorch headers (slow to compile; rebuildable against any LibTorch,
# e.g. a CUDA build through CMAKE_PREFIX_PATH).
#   cvml::train_core  the networks, losses and weights IO: needs only cvml::common and LibTorch
#                     (what -DCVML_TORCH_ONLY=ON builds)
#   cvml::train       the loader adapter, metrics, config and training loop (needs the whole suite)
cvml_library(train_core train_core TORCH SOURCES src/model.cpp src/losses.cpp src/weights.cpp)
target_link_libraries(cvml_train_core PUBLIC cvml::common ${TORCH_LIBRARIES})
if(NOT CVML_TORCH_ONLY)
  find_package(tomlplusplus REQUIRED)
  cvml_library(train train TORCH SOURCES
    src/metrics.cpp
    src/torch_batch.cpp
    src/config.cpp
    src/data.cpp
    src/eval_stats.cpp
    src/evaluation.cpp
    src/figures.cpp
    src/trainer.cpp
    src/weight_average.cpp)
  target_link_libraries(cvml_train PUBLIC cvml::train_core cvml::data cvml::loader
                        PRIVATE tomlplusplus::tomlplusplus ${CMAKE_DL_LIBS})
endif()
