# libFuzzer targets, one per decoder: fuzz_<name>.cpp -> xcal_fuzz_<name>. Needs clang.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(WARNING "XCAL_FUZZ=ON needs clang (CMAKE_CXX_COMPILER=clang++); fuzzers not built")
  return()
endif()
set(XCAL_FUZZ_SUBJECTS flash_frames flash_structure ola_l2 spice_daf spice_text telemetry)
foreach(subject ${XCAL_FUZZ_SUBJECTS})
  add_executable(xcal_fuzz_${subject} fuzz_${subject}.cpp)
  target_compile_options(xcal_fuzz_${subject} PRIVATE -fsanitize=fuzzer,address)
  target_link_options(xcal_fuzz_${subject} PRIVATE -fsanitize=fuzzer,address)
  target_link_libraries(xcal_fuzz_${subject} PRIVATE xcal_lidar TBB::tbb)
endforeach()
# The raw flash fuzzer decodes through the isolated decoder (its child is the fuzzer itself);
# that file needs only xcal_lidar, so the fuzz build stays small.
if(TARGET xcal_fuzz_flash_frames)
  target_sources(xcal_fuzz_flash_frames PRIVATE ${PROJECT_SOURCE_DIR}/pipelines/isolated_decode.cpp)
endif()
# Coverage feedback and ASan inside the decoders themselves, not only in the harnesses (this
# build folder exists for fuzzing only: scripts/fuzz.sh configures it with XCAL_FUZZ=ON).
target_compile_options(xcal_lidar PRIVATE -fsanitize=fuzzer-no-link,address -fno-omit-frame-pointer)
