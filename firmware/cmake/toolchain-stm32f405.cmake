# Cross toolchain: STM32F405 (Cortex-M4F, 1 MB flash, 128 KB SRAM + 64 KB CCM) with
# arm-none-eabi-gcc and newlib-nano.
#   cmake -S firmware -B build/stm32 -DCMAKE_TOOLCHAIN_FILE=firmware/cmake/toolchain-stm32f405.cmake -DSL_TARGET=stm32f405
set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR arm)

find_program(ARM_GCC arm-none-eabi-gcc REQUIRED)
find_program(ARM_GXX arm-none-eabi-g++)
find_program(ARM_OBJCOPY arm-none-eabi-objcopy REQUIRED)
find_program(ARM_SIZE arm-none-eabi-size REQUIRED)
set(CMAKE_C_COMPILER "${ARM_GCC}")
if(ARM_GXX)
  set(CMAKE_CXX_COMPILER "${ARM_GXX}")
endif()
set(CMAKE_OBJCOPY "${ARM_OBJCOPY}" CACHE FILEPATH "objcopy")
set(SL_SIZE_TOOL "${ARM_SIZE}" CACHE FILEPATH "size report tool")

set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY)
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)

set(SL_ARM_CPU_FLAGS "-mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard")
set(CMAKE_C_FLAGS_INIT "${SL_ARM_CPU_FLAGS} -ffunction-sections -fdata-sections")
set(CMAKE_CXX_FLAGS_INIT "${CMAKE_C_FLAGS_INIT}")
# newlib-nano; no semihosting library (the bench build does its own two semihosting calls),
# no system calls (nosys stubs are never reached: the firmware makes none).
set(CMAKE_EXE_LINKER_FLAGS_INIT "${SL_ARM_CPU_FLAGS} --specs=nano.specs --specs=nosys.specs -Wl,--gc-sections")
