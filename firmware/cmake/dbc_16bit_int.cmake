# cmake -DIN=softloop_dbc.c -DOUT=softloop_dbc_int16.c -P dbc_16bit_int.cmake
# cantools' generated C sign-extends 24-bit signals with `(x & (1u << 23))`, which assumes a
# 32-bit int; where int has 16 bits (AVR) the shift overflows and negative values decode as
# positive. This copy widens the constant to unsigned long (the same value on 32-bit targets).
file(READ "${IN}" src)
string(REGEX REPLACE "\\(1u << ([0-9]+)\\)" "(1ul << \\1)" src "${src}")
string(REGEX MATCH "[^0-9a-zA-Z_]1u? << (1[6-9]|2[0-9]|3[01])[^0-9]" bad "${src}")
if(bad)
  message(FATAL_ERROR "dbc_16bit_int: a shift beyond 16 bits is left in ${IN}: '${bad}'")
endif()
file(WRITE "${OUT}" "${src}")
