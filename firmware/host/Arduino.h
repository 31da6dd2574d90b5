// Host shim of the few Arduino core pieces the sketch uses, for the host
// build of tests/firmware.rs (not firmware: the AVR build uses the real core).
//
// The sketch is compiled as arduino-mk compiles it (`-x c++ -include
// Arduino.h`), with this directory first on the include path so that this
// file and Wire.h stand in for the core's.
//
// Time is virtual: host.cpp sets it, and it only moves between calls of
// loop(). millis()/micros() return 32-bit values, as the AVR core's
// `unsigned long` (32 bits there; 64 on the host) does, so the sketch's
// wrap-around arithmetic is the AVR's.
#ifndef FLOWSHADOW_HOST_ARDUINO_H
#define FLOWSHADOW_HOST_ARDUINO_H

#include <stddef.h>
#include <stdint.h>
#include <string.h>

typedef uint8_t byte;
typedef bool boolean;

uint32_t millis();
uint32_t micros();

// Serial: the bytes the sketch writes go to stdout, unchanged.
class HardwareSerial {
 public:
  void begin(unsigned long baud);
  size_t write(uint8_t c);
  size_t write(const uint8_t *buffer, size_t size);
};

extern HardwareSerial Serial;

void setup();
void loop();

#endif
