cmake_minimum_required(VERSION 3.25)
project(cvml VERSION 0.1.0 LANGUAGES CXX)

# Release unless the user says otherwise.
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
list(APPEND CMAKE_MODULE_PATH ${CMAKE_CURRENT_SOURCE_DIR}/cmake /usr/share/cmake/geographiclib)

option(CVML_WERROR "Treat compiler warnings as errors" OFF)
option(CVML_SANITIZE "Build non-torch targets with AddressSanitizer + UndefinedBehaviorSanitizer" OFF)
option(CVML_BUILD_TRAIN "Build train/ (needs LibTorch)" ON)
option(CVML_BUILD_TESTS "Build the tests" ON)

include(CvmlTargets)

if(CVML_SANITIZE AND CVML_BUILD_TRAIN)
  # Debian's LibTorch is not built with ASan; train/ is left out of sanitizer builds.
  message(STATUS "CVML_SANITIZE: train/ is not built (LibTorch is not ASan-instrumented)")
  set(CVML_BUILD_TRAIN OFF)
endif()

find_package(GDAL 3.6 REQUIRED)
find_package(GeographicLib REQUIRED)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs)
find_package(OpenImageIO REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(spdlog REQUIRED)
find_package(CLI11 REQUIRED)
find_package(OpenSSL REQUIRED COMPONENTS Crypto)
find_package(Threads REQUIRED)

add_subdirectory(common)
add_subdirectory(libgeo)
add_subdirectory(libdata)
add_subdirectory(splits)
if(CVML_BUILD_TRAIN)
  find_package(Torch REQUIRED)
  add_subdirectory(train)
endif()
add_subdirectory(tools)

if(CVML_BUILD_TESTS)
  enable_testing()
  find_package(Catch2 2 REQUIRED)
  include(Catch)
  add_subdirectory(tests)
endif()
