cvml_test_executable(train TORCH SOURCES test_metrics.cpp test_torch_batch.cpp test_model.cpp test_trainer.cpp
  LIBS cvml::train)
add_dependencies(cvml_tests_train cvml-train cvml-synth)
