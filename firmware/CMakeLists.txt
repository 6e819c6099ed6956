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

# --- board images (cross builds): cmake/targets.cmake; the host-only parts below are skipped ---
if(SL_TARGET)
  include("${CMAKE_CURRENT_SOURCE_DIR}/cmake/targets.cmake")
  return()
endif()

# --- host HAL and the emulator ---
file(GLOB SL_HAL_HOST_SOURCES CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/src/hal/host/*.c")
list(FILTER SL_HAL_HOST_SOURCES EXCLUDE REGEX ".*/main_emu\\.c$")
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
if(SL_BUILD_TESTS)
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
endif()
