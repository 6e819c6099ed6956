# simavr_pil: the ATmega2560 HIL image in simavr with USART0 on a pty (simavr_pil.c), built with
# the host compiler against Debian's libsimavr-dev / libsimavrparts1 (uart_pty part):
#   cmake -S firmware/pil -B build/simavr_pil -G Ninja && cmake --build build/simavr_pil
# (make targets does this). simavr.pc names libelf.pc, which libsimavr-dev does not bring, so
# the headers and libraries are found directly.
cmake_minimum_required(VERSION 3.20)
project(softloop_simavr_pil C)
set(CMAKE_C_STANDARD 99)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()

find_path(SIMAVR_INCLUDE_DIR sim_avr.h PATH_SUFFIXES simavr)
find_path(SIMAVR_PARTS_INCLUDE_DIR uart_pty.h PATH_SUFFIXES simavr/parts)
find_library(SIMAVR_LIB simavr)
find_library(SIMAVR_PARTS_LIB simavrparts)
if(NOT SIMAVR_INCLUDE_DIR OR NOT SIMAVR_PARTS_INCLUDE_DIR OR NOT SIMAVR_LIB OR NOT SIMAVR_PARTS_LIB)
  message(FATAL_ERROR "simavr_pil needs libsimavr and its parts (uart_pty): Debian libsimavr-dev libsimavrparts1")
endif()
find_package(Threads REQUIRED)

add_executable(simavr_pil simavr_pil.c)
target_include_directories(simavr_pil PRIVATE "${SIMAVR_INCLUDE_DIR}" "${SIMAVR_PARTS_INCLUDE_DIR}")
target_link_libraries(simavr_pil PRIVATE "${SIMAVR_PARTS_LIB}" "${SIMAVR_LIB}" Threads::Threads util)
target_compile_options(simavr_pil PRIVATE -Wall -Wextra -Werror)
