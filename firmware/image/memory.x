/* Sized to a real part: the STM32H743 of a Cube Orange (PX4's and ArduPilot's usual
   Cortex-M7 flight controller): 2 MiB of flash and 128 KiB of DTCM RAM, which the H743
   maps at 0x20000000 just as QEMU's mps2-an500 maps its RAM. Flash starts at 0x0 here
   because mps2-an500 runs code from there (the H743 maps its flash at 0x08000000); only
   the origin differs from the part, never the size, so an image that links here fits it. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 2M
  RAM   : ORIGIN = 0x20000000, LENGTH = 128K
}
