cvml_test_executable(train TORCH SOURCES test_metrics.cpp test_torch_batch.cpp test_model.cpp test_trainer.cpp test_eval.cpp test_weight_average.cpp
  LIBS cvml::train opencv_core opencv_imgcodecs GDAL::GDAL)
add_dependencies(cvml_tests_train cvml-train cvml-eval cvml-synth cvml-test-peak-rss)
