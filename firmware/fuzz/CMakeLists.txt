# libFuzzer harnesses (SL_FUZZ=ON, clang): make fuzz runs each for FUZZ_SECONDS, make test runs
# each a few seconds on its committed corpus (corpus/<harness>/). Everything they link is built
# with ASan + UBSan and libFuzzer coverage (firmware/CMakeLists.txt, SL_FUZZ).
set(SL_FUZZ_FLAGS -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all)

function(sl_fuzzer name src)
  add_executable(${name} ${src})
  target_compile_options(${name} PRIVATE ${SL_FUZZ_FLAGS} -Wall -Wextra -Werror)
  target_link_options(${name} PRIVATE ${SL_FUZZ_FLAGS})
  target_link_libraries(${name} PRIVATE ${ARGN})
endfunction()

sl_fuzzer(fuzz_cobs fuzz_cobs.c sl_core)
sl_fuzzer(fuzz_frame fuzz_frame.c sl_core)
# the link parser and the dispatch: the host HAL, with the calls to check wrapped (--wrap)
sl_fuzzer(fuzz_link fuzz_link.c sl_hal_host)
target_link_options(fuzz_link PRIVATE -Wl,--wrap=fw_on_message)
sl_fuzzer(fuzz_dispatch fuzz_dispatch.c sl_hal_host)
target_link_options(fuzz_dispatch PRIVATE -Wl,--wrap=hal_valves_set -Wl,--wrap=hal_valves_force_safe -Wl,--wrap=sl_pid_step)

# the dispatch again in the image with the committed default model (PREDICTIVE runs)
set(SL_FUZZ_MODEL "${CMAKE_CURRENT_SOURCE_DIR}/../src/models/default_deepc.h")
add_library(sl_core_fuzz_model STATIC ${SL_CORE_SOURCES})
target_include_directories(sl_core_fuzz_model PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/../src")
target_link_libraries(sl_core_fuzz_model PUBLIC sl_dbc m)
target_compile_definitions(sl_core_fuzz_model PUBLIC "SL_MODEL_HEADER=\"${SL_FUZZ_MODEL}\"")
add_library(sl_hal_host_fuzz_model STATIC ${SL_HAL_HOST_SOURCES})
target_compile_definitions(sl_hal_host_fuzz_model PRIVATE _GNU_SOURCE)
target_link_libraries(sl_hal_host_fuzz_model PUBLIC sl_core_fuzz_model util)
sl_fuzzer(fuzz_dispatch_model fuzz_dispatch.c sl_hal_host_fuzz_model)
target_link_options(fuzz_dispatch_model PRIVATE -Wl,--wrap=hal_valves_set -Wl,--wrap=hal_valves_force_safe -Wl,--wrap=sl_pid_step)
