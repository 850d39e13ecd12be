# One test program per module (tests/<module>/*_test.cpp), so that the suite links few binaries.
# Tests find fixtures and the shared data through these definitions.
set(XCAL_TEST_DEFS XCAL_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
    XCAL_SHARED_DATA_DIR="${PROJECT_SOURCE_DIR}/../shared/data"
    XCAL_BINARY_DIR="${PROJECT_BINARY_DIR}")
set(XCAL_LIDAR_TESTS
    lidar/aberration_test.cpp
    lidar/campaign_test.cpp
    lidar/ephemeris_test.cpp
    lidar/flash_frames_test.cpp
    lidar/frames_test.cpp
    lidar/measurement_model_test.cpp
    lidar/ola_l2_test.cpp
    lidar/spice_daf_test.cpp
    lidar/spice_dsk_test.cpp
    lidar/spice_dsk_writer_test.cpp
    lidar/spice_frames_test.cpp
    lidar/spice_campaign_test.cpp
    lidar/spice_pool_test.cpp
    lidar/spice_sincpt_test.cpp
    lidar/spice_spk_test.cpp
    lidar/telemetry_test.cpp
    lidar/time_test.cpp
    lidar/world_test.cpp)
set(XCAL_DTM_TESTS
    dtm/cgal_reference_test.cpp
    dtm/mesh_checks_test.cpp
    dtm/mesh_io_test.cpp
    dtm/ray_scene_test.cpp
    dtm/terrain_test.cpp
    dtm/voxel_dtm_test.cpp)
set(XCAL_REGISTRATION_TESTS
    registration/calibration_icp_test.cpp
    registration/calibration_test.cpp
    registration/icp_test.cpp
    registration/limb_crossings_test.cpp
    registration/outliers_test.cpp
    registration/range_jumps_test.cpp
    registration/savitzky_golay_test.cpp
    registration/scan_estimators_test.cpp
    registration/statistics_test.cpp)
set(XCAL_PIPELINES_TESTS
    pipelines/cli_checks_test.cpp
    pipelines/csv_fields_test.cpp
    pipelines/isolated_decode_test.cpp
    pipelines/isolated_run_test.cpp
    pipelines/limb_run_test.cpp
    pipelines/limb_track_test.cpp
    pipelines/report_json_test.cpp
    pipelines/run_bad_input_test.cpp
    pipelines/run_test.cpp
    pipelines/sim_limb_test.cpp
    pipelines/sim_spice_test.cpp
    pipelines/simulate_test.cpp
    pipelines/workflow_test.cpp)
foreach(module lidar dtm registration pipelines)
  string(TOUPPER ${module} MODULE)
  set(sources ${XCAL_${MODULE}_TESTS})
  if(sources)
    add_executable(xcal_${module}_tests ${sources})
    # Each module's tests link that module only, so one module's breakage stays its own.
    target_link_libraries(xcal_${module}_tests PRIVATE xcal_${module} GTest::gtest
                          GTest::gtest_main TBB::tbb fmt::fmt nlohmann_json::nlohmann_json)
    target_compile_definitions(xcal_${module}_tests PRIVATE ${XCAL_TEST_DEFS})
    if(module STREQUAL "pipelines")
      # The end-to-end tests run the executable (found through XCAL_EXE).
      # A test-only xcal whose flash decoder child obeys XCAL_DECODER_FAULT (pipelines/main.cpp,
      # XCAL_DECODER_FAULT_INJECTION): the shipped xcal is compiled without it.
      add_executable(xcal_decoder_faults ${PROJECT_SOURCE_DIR}/pipelines/main.cpp)
      target_compile_definitions(xcal_decoder_faults PRIVATE XCAL_DECODER_FAULT_INJECTION=1)
      target_link_libraries(xcal_decoder_faults PRIVATE xcal_pipelines CLI11::CLI11 fmt::fmt
                            TBB::tbb)
      add_dependencies(xcal_pipelines_tests xcal xcal_decoder_faults)
      gtest_discover_tests(xcal_${module}_tests DISCOVERY_TIMEOUT 120
                           PROPERTIES ENVIRONMENT
                           "XCAL_EXE=$<TARGET_FILE:xcal>;XCAL_FAULTS_EXE=$<TARGET_FILE:xcal_decoder_faults>")
    else()
      gtest_discover_tests(xcal_${module}_tests DISCOVERY_TIMEOUT 120)
    endif()
  endif()
endforeach()

# The Python package (pipelines/python): pytest with Debian's interpreter, when both exist.
if(TARGET _xcal AND EXISTS /usr/bin/python3)
  execute_process(COMMAND /usr/bin/python3 -c "import pytest, numpy"
                  RESULT_VARIABLE xcal_pytest_missing OUTPUT_QUIET ERROR_QUIET)
  if(xcal_pytest_missing EQUAL 0)
    add_test(NAME python_module
             COMMAND /usr/bin/python3 -m pytest -q -p no:cacheprovider
                     ${CMAKE_CURRENT_SOURCE_DIR}/python)
    set_tests_properties(python_module PROPERTIES
      ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/python;XCAL_BINARY_DIR=${PROJECT_BINARY_DIR};XCAL_SOURCE_DIR=${PROJECT_SOURCE_DIR}"
      TIMEOUT 600)
  else()
    message(STATUS "pytest or numpy missing for /usr/bin/python3: the Python module's tests are off")
  endif()
endif()
