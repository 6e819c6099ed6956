# softloop bench solver: our DeePC step vs OSQP embedded on the paper-size DeePC problem set.
#   host: cmake -S firmware/bench/solver -B build/solver-bench-host -DSB_GEN_DIR=<gen> [-DSL_PYTHON=.venv/bin/python]
#   M4:   cmake -S firmware/bench/solver -B build/solver-bench-m4 -DSB_GEN_DIR=<gen> \
#               -DCMAKE_TOOLCHAIN_FILE=firmware/cmake/toolchain-stm32f405.cmake
# SB_GEN_DIR is what `python -m host.codegen.solver_bench --out <gen>` writes (model header,
# problems, OSQP embedded sources: build outputs, never committed). Without SB_GEN_DIR the
# configure step runs that generator itself into <build>/gen (needs SL_PYTHON).
# host.bench.bench_solver does all of this.
cmake_minimum_required(VERSION 3.16)
project(softloop_solver_bench C)

set(SB_FW "${CMAKE_CURRENT_SOURCE_DIR}/../..")
get_filename_component(SB_FW "${SB_FW}" ABSOLUTE)
get_filename_component(SB_ROOT "${SB_FW}/.." ABSOLUTE)
set(SB_GEN_DIR "" CACHE PATH "generated model header, problems and OSQP sources")
set(SB_PROBLEMS 100 CACHE STRING "problems to generate when SB_GEN_DIR is not given")
if(NOT SB_GEN_DIR)
  if(NOT SL_PYTHON)
    message(FATAL_ERROR "give -DSB_GEN_DIR=<dir> (python -m host.codegen.solver_bench --out <dir>) or -DSL_PYTHON")
  endif()
  set(SB_GEN_DIR "${CMAKE_BINARY_DIR}/gen")
  execute_process(COMMAND "${SL_PYTHON}" -m host.codegen.solver_bench --out "${SB_GEN_DIR}" --problems ${SB_PROBLEMS}
                  WORKING_DIRECTORY "${SB_ROOT}" RESULT_VARIABLE sb_rc)
  if(NOT sb_rc EQUAL 0)
    message(FATAL_ERROR "host.codegen.solver_bench failed (${sb_rc})")
  endif()
endif()
foreach(f paper_deepc.h problems.h osqp/sb_workspace.c osqp/osqp_configure.h)
  if(NOT EXISTS "${SB_GEN_DIR}/${f}")
    message(FATAL_ERROR "${SB_GEN_DIR}/${f} is missing: run python -m host.codegen.solver_bench --out ${SB_GEN_DIR}")
  endif()
endforeach()

file(GLOB SB_OSQP_SOURCES CONFIGURE_DEPENDS "${SB_GEN_DIR}/osqp/src/*.c")
add_library(sb_osqp STATIC ${SB_OSQP_SOURCES} "${SB_GEN_DIR}/osqp/sb_workspace.c")
target_include_directories(sb_osqp PUBLIC "${SB_GEN_DIR}/osqp" "${SB_GEN_DIR}/osqp/inc/public"
                                          "${SB_GEN_DIR}/osqp/inc/private")
# -fsingle-precision-constant: OSQP's float32 build has double literals (e.g. 1.0) that would
# otherwise promote float arithmetic to software double on the Cortex-M4.
target_compile_options(sb_osqp PRIVATE -O2 -w -fsingle-precision-constant)

set(SB_SOURCES "${CMAKE_CURRENT_SOURCE_DIR}/sb_harness.c" "${SB_FW}/src/predict/qp.c"
               "${SB_FW}/src/predict/deepc.c")
if(CMAKE_SYSTEM_PROCESSOR STREQUAL "arm")
  set(SB_EXE solver_bench_m4)
  add_executable(${SB_EXE} ${SB_SOURCES} "${CMAKE_CURRENT_SOURCE_DIR}/m4/sb_m4.c")
  set_target_properties(${SB_EXE} PROPERTIES SUFFIX ".elf")
  target_link_options(${SB_EXE} PRIVATE -nostartfiles -T "${CMAKE_CURRENT_SOURCE_DIR}/m4/sb_m4.ld"
                      "-Wl,-Map=${CMAKE_CURRENT_BINARY_DIR}/${SB_EXE}.map")
  set_target_properties(${SB_EXE} PROPERTIES LINK_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/m4/sb_m4.ld")
else()
  set(SB_EXE solver_bench_host)
  add_executable(${SB_EXE} ${SB_SOURCES} "${CMAKE_CURRENT_SOURCE_DIR}/sb_host.c")
  target_compile_options(${SB_EXE} PRIVATE -g)
  target_compile_options(sb_osqp PRIVATE -g)
endif()
# -O2 as the STM32 firmware builds its sources (cmake/targets.cmake)
target_compile_options(${SB_EXE} PRIVATE -O2 -std=c99 -Wall -Wextra)
target_compile_definitions(${SB_EXE} PRIVATE "SL_MODEL_HEADER=\"${SB_GEN_DIR}/paper_deepc.h\"")
target_include_directories(${SB_EXE} PRIVATE "${SB_FW}/src" "${SB_GEN_DIR}")
target_link_libraries(${SB_EXE} PRIVATE sb_osqp m)
