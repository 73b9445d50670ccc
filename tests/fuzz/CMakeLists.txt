# libFuzzer targets (-DCVML_FUZZ=ON with clang; see fuzz_support.hpp and bench/fuzz.sh). Each
# cvml_fuzz_<name> has a seed corpus in corpus/<name>/.
set(CVML_FUZZ_TARGETS poses_csv gpx npy robotcar vigor decode stitch_tile stitch_names stitch_index stitch_gcp manifest)
foreach(name IN LISTS CVML_FUZZ_TARGETS)
  add_executable(cvml_fuzz_${name} fuzz_${name}.cpp)
  target_link_libraries(cvml_fuzz_${name} PRIVATE cvml::splits cvml::data cvml::geo opencv_core opencv_imgcodecs GDAL::GDAL)
  target_include_directories(cvml_fuzz_${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR} ${OpenCV_INCLUDE_DIRS})
  cvml_configure_target(cvml_fuzz_${name})
  target_link_options(cvml_fuzz_${name} PRIVATE -fsanitize=fuzzer)
endforeach()
add_custom_target(cvml_fuzz)
foreach(name IN LISTS CVML_FUZZ_TARGETS)
  add_dependencies(cvml_fuzz cvml_fuzz_${name})
endforeach()
