# SoftLoop firmware: host build (fw_emu emulator + GoogleTest unit tests).
# Cross builds for the boards use the toolchain files in cmake/ (see README).
cmake_minimum_required(VERSION 3.20)
# A relative toolchain file is taken from the repository root (as the README's commands give it).
if(CMAKE_TOOLCHAIN_FILE AND NOT IS_ABSOLUTE "${CMAKE_TOOLCHAIN_FILE}"
   AND EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/../${CMAKE_TOOLCHAIN_FILE}")
  get_filename_component(CMAKE_TOOLCHAIN_FILE "${CMAKE_CURRENT_SOURCE_DIR}/../${CMAKE_TOOLCHAIN_FILE}" ABSOLUTE)
  set(CMAKE_TOOLCHAIN_FILE "${CMAKE_TOOLCHAIN_FILE}" CACHE FILEPATH "toolchain file" FORCE)
endif()
project(softloop_firmware C CXX)

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()

# --- sanitizer and fuzz builds (host only; each in its own build dir: make test-sanitize uses
# build/asan, make fuzz build/fuzz). SL_SANITIZE: everything, the unit tests included, with ASan +
# UBSan, the first report aborts (-fno-sanitize-recover=all). SL_FUZZ: the same with clang, plus
# the libFuzzer harnesses of fuzz/ (fuzz/CMakeLists.txt; make fuzz configures it with
# -DSL_BUILD_TESTS=OFF).
option(SL_SANITIZE "Build with -fsanitize=address,undefined -fno-sanitize-recover=all" OFF)
option(SL_FUZZ "Build the libFuzzer harnesses in fuzz/ with clang, ASan and UBSan" OFF)
if(SL_SANITIZE OR SL_FUZZ)
  if(SL_TARGET)
    message(FATAL_ERROR "SL_SANITIZE / SL_FUZZ are host builds; not with SL_TARGET=${SL_TARGET}")
  endif()
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined -fno-sanitize-recover=all)
endif()
if(SL_SANITIZE)
  # -Og and line tables only (after the build type's -O2 -g, so they win): instrumented at -O2 -g
  # the Eigen-heavy tests compile several times slower (test_qp.cpp alone: 188 s of CPU, GCC 12);
  # the whole build takes 2m44 of CPU at -Og -g1 (4m35 at -O1 -g1) and ctest runs in 13 s (59 s
  # at -O0, where the Eigen oracles crawl). Reports still name file:line.
  add_compile_options(-Og -g1)
endif()
if(SL_FUZZ)
  if(NOT CMAKE_C_COMPILER_ID STREQUAL "Clang" OR NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "SL_FUZZ needs clang (libFuzzer): -DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++")
  endif()
  add_compile_options(-fsanitize=fuzzer-no-link) # coverage for libFuzzer in every library
endif()

get_filename_component(SL_REPO_ROOT "${CMAKE_CURRENT_SOURCE_DIR}/.." ABSOLUTE)
set(SL_PYTHON "${SL_REPO_ROOT}/.venv/bin/python" CACHE FILEPATH "Python with cantools (the project's .venv)")
set(SL_DBC "${SL_REPO_ROOT}/protocol/softloop.dbc")
set(SL_GEN_DIR "${CMAKE_CURRENT_BINARY_DIR}/generated")

# --- pack/unpack C generated from the DBC by cantools (never committed) ---
add_custom_command(
  OUTPUT "${SL_GEN_DIR}/softloop_dbc.c" "${SL_GEN_DIR}/softloop_dbc.h"
  COMMAND "${CMAKE_COMMAND}" -E make_directory "${SL_GEN_DIR}"
  COMMAND "${SL_PYTHON}" -m cantools generate_c_source "${SL_DBC}"
          --database-name softloop_dbc --use-float -o "${SL_GEN_DIR}"
  DEPENDS "${SL_DBC}"
  COMMENT "cantools: generating DBC pack/unpack C from protocol/softloop.dbc"
  VERBATIM)

set(SL_WARN -Wall -Wextra -Wpedantic -Wshadow -Wdouble-promotion -Wconversion -Wno-sign-conversion)

add_library(sl_dbc STATIC "${SL_GEN_DIR}/softloop_dbc.c")
target_include_directories(sl_dbc PUBLIC "${SL_GEN_DIR}")

file(GLOB SL_CORE_SOURCES CONFIGURE_DEPENDS
  "${CMAKE_CURRENT_SOURCE_DIR}/src/core/*.c"
  "${CMAKE_CURRENT_SOURCE_DIR}/src/control/*.c"
  "${CMAKE_CURRENT_SOURCE_DIR}/src/comm/*.c"
  "${CMAKE_CURRENT_SOURCE_DIR}/src/predict/*.c")
add_library(sl_core STATIC ${SL_CORE_SOURCES})
target_include_directories(sl_core PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/src")
target_link_libraries(sl_core PUBLIC sl_dbc m)
target_compile_options(sl_core PRIVATE ${SL_WARN} -Werror)
add_dependencies(sl_core sl_dbc)

# --- the model header built into this image (softloop codegen; `softloop flash` sets it) ---
# -DSL_MODEL_HEADER=path/to/model.h (relative: to the repository root). sl_core gets
# SL_MODEL_HEADER="\"<absolute path>\"" (qp.h and deepc.c `#include SL_MODEL_HEADER`; core/firmware.c
# checks it with models/model_check.h and reports it in MODEL_INFO). A model image is a different
# image: it gets its own build dir (softloop flash: build/emu-<hash>, build/<target>-<hash>) and
# never replaces the default ones (build/host, build/atmega2560, build/stm32f405).
set(SL_MODEL_HEADER "" CACHE FILEPATH "model header (softloop codegen) built into this image; empty: none")
if(SL_MODEL_HEADER)
  get_filename_component(SL_MODEL_HEADER_ABS "${SL_MODEL_HEADER}" ABSOLUTE BASE_DIR "${SL_REPO_ROOT}")
  if(NOT EXISTS "${SL_MODEL_HEADER_ABS}")
    message(FATAL_ERROR "SL_MODEL_HEADER: no such file: ${SL_MODEL_HEADER_ABS}")
  endif()
  get_filename_component(sl_bin "${CMAKE_CURRENT_BINARY_DIR}" ABSOLUTE)
  foreach(sl_default host atmega2560 stm32f405)
    if(sl_bin STREQUAL "${SL_REPO_ROOT}/build/${sl_default}")
      unset(SL_MODEL_HEADER CACHE) # leave that dir's cache as it was
      message(FATAL_ERROR "SL_MODEL_HEADER: build/${sl_default} is the image without a model; build a "
                          "model image in its own dir (softloop flash uses build/emu-<hash>, build/<target>-<hash>)")
    endif()
  endforeach()
  target_compile_definitions(sl_core PRIVATE "SL_MODEL_HEADER=\"${SL_MODEL_HEADER_ABS}\"")
  # The content hash and the arrays' element counts, checked before anything compiles (the
  # preprocessor cannot hash; model_check.h checks the dimension macros and declared sizes).
  add_custom_command(
    OUTPUT "${CMAKE_CURRENT_BINARY_DIR}/model_check.stamp"
    COMMAND "${CMAKE_COMMAND}" -E env "PYTHONPATH=${SL_REPO_ROOT}"
            "${SL_PYTHON}" -m host.target.flash check "${SL_MODEL_HEADER_ABS}"
    COMMAND "${CMAKE_COMMAND}" -E touch "${CMAKE_CURRENT_BINARY_DIR}/model_check.stamp"
    DEPENDS "${SL_MODEL_HEADER_ABS}" "${SL_REPO_ROOT}/host/target/flash.py"
    COMMENT "softloop flash check: model header ${SL_MODEL_HEADER_ABS}"
    VERBATIM)
  add_custom_target(sl_model_check DEPENDS "${CMAKE_CURRENT_BINARY_DIR}/model_check.stamp")
  add_dependencies(sl_core sl_model_check)
  message(STATUS "model header: ${SL_MODEL_HEADER_ABS}")
endif()

# --- board images (cross builds): cmake/targets.cmake; the host-only parts below are skipped ---
if(SL_TARGET)
  include("${CMAKE_CURRENT_SOURCE_DIR}/cmake/targets.cmake")
  return()
endif()

# --- host HAL and the emulator ---
file(GLOB SL_HAL_HOST_SOURCES CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/src/hal/host/*.c")
list(FILTER SL_HAL_HOST_SOURCES EXCLUDE REGEX ".*/main_emu\\.c$")
# the valves' PWM timer model, shared with the HIL board images (cmake/targets.cmake)
list(APPEND SL_HAL_HOST_SOURCES "${CMAKE_CURRENT_SOURCE_DIR}/src/hal/hil/hil_pwm.c")
if(SL_HAL_HOST_SOURCES)
  add_library(sl_hal_host STATIC ${SL_HAL_HOST_SOURCES})
  target_compile_definitions(sl_hal_host PRIVATE _GNU_SOURCE)
  target_link_libraries(sl_hal_host PUBLIC sl_core util)
  target_compile_options(sl_hal_host PRIVATE ${SL_WARN} -Werror)
endif()
if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/src/hal/host/main_emu.c")
  add_executable(fw_emu src/hal/host/main_emu.c)
  target_compile_definitions(fw_emu PRIVATE _GNU_SOURCE)
  target_link_libraries(fw_emu PRIVATE sl_hal_host)
  target_compile_options(fw_emu PRIVATE ${SL_WARN} -Werror)
endif()

# --- unit tests: GoogleTest (Debian's googletest), Eigen as numeric oracle ---
option(SL_BUILD_TESTS "Build the GoogleTest unit tests" ON)
# The unit tests are written against the image without a model (BootsToIdleAndReportsNoModel;
# test_deepc_fw.cpp compiles its own model): a model image builds fw_emu only.
if(SL_BUILD_TESTS AND NOT SL_MODEL_HEADER)
  enable_testing()
  find_package(GTest REQUIRED)
  find_package(Eigen3 3.3 REQUIRED NO_MODULE)
  file(GLOB SL_TEST_SOURCES CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/tests/*.cpp")
  if(SL_TEST_SOURCES)
    add_executable(fw_tests ${SL_TEST_SOURCES})
    target_link_libraries(fw_tests PRIVATE sl_core GTest::gtest GTest::gtest_main Eigen3::Eigen)
    if(TARGET sl_hal_host)
      target_link_libraries(fw_tests PRIVATE sl_hal_host)
    endif()
    target_compile_definitions(fw_tests PRIVATE SL_REPO_ROOT="${SL_REPO_ROOT}")
    include(GoogleTest)
    gtest_discover_tests(fw_tests WORKING_DIRECTORY "${SL_REPO_ROOT}" DISCOVERY_TIMEOUT 30)
  endif()
  # The firmware with a model: the whole application (core, HAL) built again with the committed
  # default model header, so that tests/model/*.cpp exercise the PREDICTIVE state end to end.
  set(SL_TEST_MODEL "${CMAKE_CURRENT_SOURCE_DIR}/src/models/default_deepc.h")
  file(GLOB SL_MODEL_TEST_SOURCES CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/tests/model/*.cpp")
  if(SL_MODEL_TEST_SOURCES)
    add_library(sl_core_model STATIC ${SL_CORE_SOURCES})
    target_include_directories(sl_core_model PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/src")
    target_link_libraries(sl_core_model PUBLIC sl_dbc m)
    target_compile_options(sl_core_model PRIVATE ${SL_WARN} -Werror)
    target_compile_definitions(sl_core_model PUBLIC "SL_MODEL_HEADER=\"${SL_TEST_MODEL}\"")
    add_library(sl_hal_host_model STATIC ${SL_HAL_HOST_SOURCES})
    target_compile_definitions(sl_hal_host_model PRIVATE _GNU_SOURCE)
    target_link_libraries(sl_hal_host_model PUBLIC sl_core_model util)
    target_compile_options(sl_hal_host_model PRIVATE ${SL_WARN} -Werror)
    add_executable(fw_model_tests ${SL_MODEL_TEST_SOURCES})
    target_link_libraries(fw_model_tests PRIVATE sl_hal_host_model GTest::gtest GTest::gtest_main Eigen3::Eigen)
    target_compile_definitions(fw_model_tests PRIVATE SL_REPO_ROOT="${SL_REPO_ROOT}")
    gtest_discover_tests(fw_model_tests WORKING_DIRECTORY "${SL_REPO_ROOT}" DISCOVERY_TIMEOUT 30
                         TEST_PREFIX "model.")
  endif()
endif()

# --- libFuzzer harnesses (SL_FUZZ=ON; make fuzz, and the fuzz smoke in make test) ---
if(SL_FUZZ)
  add_subdirectory(fuzz)
endif()
