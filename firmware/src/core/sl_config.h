/* SoftLoop firmware: compile-time sizes shared by every module. */
#ifndef SL_CONFIG_H
#define SL_CONFIG_H

#define SL_MAX_CHAMBERS 8u      /* pressure channels an image can drive (DBC telemetry carries 8) */
#define SL_TICK_HZ 1000u        /* control tick rate */
#define SL_TICK_US 1000u        /* control tick period in microseconds */
#define SL_MAX_OUTPUTS 48u      /* measurement vector elements (DBC MEASUREMENT carries 48) */

#endif
