/* STM32F405xG: 1 MB flash, 128 KB SRAM (SRAM1 112 KB + SRAM2 16 KB, contiguous), 64 KB CCM
 * (RM0090 2.3). The firmware's state (.data, .bss) and the stack live in SRAM; CCM (no DMA, no
 * bus matrix access) is left for future core-only buffers via section .ccmram (NOLOAD). */
ENTRY(Reset_Handler)

MEMORY
{
  FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K
  SRAM  (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
  CCM   (rw)  : ORIGIN = 0x10000000, LENGTH = 64K
}

_stack_size = 8K;                       /* checked below: .data + .bss + stack must fit SRAM */
_estack = ORIGIN(SRAM) + LENGTH(SRAM);  /* initial MSP: top of SRAM, full-descending */

SECTIONS
{
  .isr_vector : { KEEP(*(.isr_vector)) } > FLASH

  .text :
  {
    *(.text .text.*)
    *(.rodata .rodata.*)
    KEEP(*(.init)) KEEP(*(.fini))
    . = ALIGN(4);
  } > FLASH

  .ARM.exidx : { *(.ARM.exidx* .gnu.linkonce.armexidx.*) } > FLASH

  .data : ALIGN(4)
  {
    _sdata = .;
    *(.data .data.*)
    . = ALIGN(4);
    _edata = .;
  } > SRAM AT > FLASH
  _sidata = LOADADDR(.data);

  .bss (NOLOAD) : ALIGN(4)
  {
    _sbss = .;
    *(.bss .bss.* COMMON)
    . = ALIGN(4);
    _ebss = .;
  } > SRAM
  end = _ebss;  /* newlib's _sbrk would start here; the firmware never allocates */

  .stack (NOLOAD) : ALIGN(8)
  {
    . = . + _stack_size;
  } > SRAM
  ASSERT(. <= _estack, "SRAM overflow: .data + .bss + stack exceed 128 KB")

  .ccmram (NOLOAD) : ALIGN(4) { *(.ccmram .ccmram.*) } > CCM

  /DISCARD/ : { *(.ARM.attributes.discard) }
}
