cvml_test_executable(train TORCH SOURCES test_metrics.cpp test_torch_batch.cpp test_model.cpp LIBS cvml::train)
