# Shared compile settings for every cvml target.
#
# cvml_configure_target(<target> [TORCH]) adds the project's warning flags, -Werror when
# CVML_WERROR is on, and the sanitizers when CVML_SANITIZE is on (ON: ASan + UBSan; thread: TSan)
# -- except for targets marked TORCH: Debian's LibTorch is not built with sanitizers, and mixing
# the two gives false reports.

function(cvml_configure_target target)
  cmake_parse_arguments(ARG "TORCH" "" "" ${ARGN})
  # -Wshadow=local is GCC's; clang (the fuzz build) has no such spelling.
  target_compile_options(${target} PRIVATE -Wall -Wextra -Wpedantic $<$<CXX_COMPILER_ID:GNU>:-Wshadow=local>
                                           -Wnon-virtual-dtor)
  if(CVML_WERROR)
    target_compile_options(${target} PRIVATE -Werror)
  endif()
  if(CVML_SANITIZE STREQUAL "thread" AND NOT ARG_TORCH)
    target_compile_options(${target} PRIVATE -fsanitize=thread -fno-omit-frame-pointer)
    target_link_options(${target} PRIVATE -fsanitize=thread)
  elseif(CVML_SANITIZE AND NOT ARG_TORCH)
    # GCC's -Wmaybe-uninitialized misfires on libstdc++'s <regex> under ASan's instrumentation.
    target_compile_options(${target} PRIVATE -fsanitize=address,undefined -fno-omit-frame-pointer
                                             -fno-sanitize-recover=undefined
                                             $<$<CXX_COMPILER_ID:GNU>:-Wno-maybe-uninitialized>)
    target_link_options(${target} PRIVATE -fsanitize=address,undefined)
  endif()
  if(CVML_FUZZ AND NOT ARG_TORCH)
    # Coverage for libFuzzer in every library; the fuzz executables link the fuzzer itself.
    target_compile_options(${target} PRIVATE -fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer
                                             -fno-sanitize-recover=undefined)
    target_link_options(${target} PRIVATE -fsanitize=address,undefined)
  endif()
endfunction()

# cvml_library(<name> <alias> SOURCES ... [TORCH]) makes lib cvml_<name> with alias cvml::<alias>,
# public include dir <folder>/include.
function(cvml_library name alias)
  cmake_parse_arguments(ARG "TORCH" "" "SOURCES" ${ARGN})
  add_library(cvml_${name} STATIC ${ARG_SOURCES})
  add_library(cvml::${alias} ALIAS cvml_${name})
  target_include_directories(cvml_${name} PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
  set_target_properties(cvml_${name} PROPERTIES POSITION_INDEPENDENT_CODE ON)
  if(ARG_TORCH)
    cvml_configure_target(cvml_${name} TORCH)
  else()
    cvml_configure_target(cvml_${name})
  endif()
endfunction()
