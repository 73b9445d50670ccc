cvml_library(common common SOURCES
  src/atomic_dir.cpp
  src/atomic_output.cpp
  src/csv.cpp
  src/error.cpp
  src/hash.cpp
  src/log.cpp
  src/parallel.cpp
  src/progress.cpp
  src/prng.cpp
  src/report.cpp
  src/temporaries.cpp
  src/text.cpp
  src/version.cpp)
target_link_libraries(cvml_common PUBLIC spdlog::spdlog nlohmann_json::nlohmann_json
                                  PRIVATE OpenSSL::Crypto)
target_compile_definitions(cvml_common PRIVATE CVML_VERSION_STRING="${PROJECT_VERSION}")
