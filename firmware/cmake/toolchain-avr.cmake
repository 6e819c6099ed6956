# Cross toolchain: ATmega2560 (Arduino Mega 2560 class, 16 MHz) with avr-gcc and avr-libc.
#   cmake -S firmware -B build/avr -DCMAKE_TOOLCHAIN_FILE=firmware/cmake/toolchain-avr.cmake -DSL_TARGET=atmega2560
set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR avr)

find_program(AVR_GCC avr-gcc REQUIRED)
find_program(AVR_GXX avr-g++)
find_program(AVR_OBJCOPY avr-objcopy REQUIRED)
find_program(AVR_SIZE avr-size REQUIRED)
set(CMAKE_C_COMPILER "${AVR_GCC}")
if(AVR_GXX)
  set(CMAKE_CXX_COMPILER "${AVR_GXX}")
endif()
set(CMAKE_OBJCOPY "${AVR_OBJCOPY}" CACHE FILEPATH "objcopy")
set(SL_SIZE_TOOL "${AVR_SIZE}" CACHE FILEPATH "size report tool")
set(SL_MCU atmega2560)
set(SL_F_CPU 16000000UL)

# No host executables can run: compiler checks build a static library instead of linking.
set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY)
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)

set(CMAKE_C_FLAGS_INIT "-mmcu=atmega2560 -DF_CPU=16000000UL -ffunction-sections -fdata-sections -fshort-enums")
set(CMAKE_CXX_FLAGS_INIT "${CMAKE_C_FLAGS_INIT}")
set(CMAKE_EXE_LINKER_FLAGS_INIT "-mmcu=atmega2560 -Wl,--gc-sections")
