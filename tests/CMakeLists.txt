# One Catch2 executable per folder, each test registered with ctest under "<folder>/<name>".

add_library(cvml_test_support STATIC support/test_main.cpp support/test_support.cpp)
target_include_directories(cvml_test_support PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/support)
target_link_libraries(cvml_test_support PUBLIC Catch2::Catch2 cvml::common)
get_filename_component(CVML_SHARED_DATA_DIR "${PROJECT_SOURCE_DIR}/../shared/data" ABSOLUTE)
target_compile_definitions(cvml_test_support PUBLIC
  CVML_TEST_DATA_DIR="${CMAKE_CURRENT_SOURCE_DIR}/data"
  CVML_SHARED_DATA_DIR="${CVML_SHARED_DATA_DIR}"
  CVML_TOOLS_DIR="${CMAKE_BINARY_DIR}/bin"
  CVML_TEST_CACHE_DIR="${CMAKE_BINARY_DIR}/test-cache")
cvml_configure_target(cvml_test_support)
add_executable(cvml-test-peak-rss support/peak_rss.cpp)
cvml_configure_target(cvml-test-peak-rss)

function(cvml_test_executable folder)
  cmake_parse_arguments(ARG "TORCH" "" "SOURCES;LIBS" ${ARGN})
  set(target cvml_tests_${folder})
  add_executable(${target} ${ARG_SOURCES})
  target_link_libraries(${target} PRIVATE cvml_test_support ${ARG_LIBS})
  if(ARG_TORCH)
    cvml_configure_target(${target} TORCH)
  else()
    cvml_configure_target(${target})
  endif()
  # ctest runs each test by name: a ';' splits the name into lists, a '[' or ']' makes CMake's list
  # splitting keep the ';' between this name and the following ones (one ctest entry for several
  # cases: "parallelForRanges cuts [0, n) ..." hid seven cases after it from ctest), and a leading
  # '-' reads as a Catch option. Refuse such names at configure time.
  foreach(src ${ARG_SOURCES})
    file(STRINGS ${CMAKE_CURRENT_SOURCE_DIR}/${src} cases REGEX "TEST_CASE\\(\"")
    foreach(line IN LISTS cases)
      if(line MATCHES "TEST_CASE\\(\"-" OR line MATCHES "TEST_CASE\\(\"[^\"]*;" OR line MATCHES "TEST_CASE\\(\"[^\"]*\\["
         OR line MATCHES "TEST_CASE\\(\"[^\"]*\\]")
        message(FATAL_ERROR "${folder}/${src}: test names must not start with '-' or hold ';', '[' or ']': ${line}")
      endif()
    endforeach()
  endforeach()
  # --warn NoTests: a ctest entry whose name matches no case fails (exit 2) instead of passing with
  # nothing run.
  catch_discover_tests(${target} TEST_PREFIX "${folder}/" EXTRA_ARGS --warn NoTests
                       PROPERTIES TIMEOUT 600 SKIP_RETURN_CODE 77)
endfunction()

add_subdirectory(common)
add_subdirectory(geo)
add_subdirectory(data)
add_subdirectory(splits)
if(CVML_BUILD_TRAIN)
  add_subdirectory(train)
endif()
add_subdirectory(tools)
