cvml_test_executable(train TORCH SOURCES test_metrics.cpp LIBS cvml::train)
