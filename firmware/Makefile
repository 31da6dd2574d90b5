# Builds arduino_whisker_array/ for an Arduino Nano (ATmega328P, 16 MHz; the
# Uno's MCU) with Debian's arduino-mk and arduino-core-avr:
#
#     apt-get install arduino-core-avr arduino-mk
#     make -C firmware            # the .hex, and its flash/RAM use
#     make -C firmware size       # the figures again
#
# The sketch is the one source: arduino-mk's own wildcards (*.ino, *.cpp in
# this directory) are replaced so that nothing else is picked up (host/ is the
# host test's shim, not firmware).

BOARD_TAG = nano
BOARD_SUB = atmega328
TARGET = arduino_whisker_array
LOCAL_INO_SRCS = arduino_whisker_array/arduino_whisker_array.ino
LOCAL_C_SRCS =
LOCAL_CPP_SRCS =
LOCAL_CC_SRCS =
LOCAL_PDE_SRCS =
LOCAL_AS_SRCS =
ARDUINO_LIBS = Wire
# For `make monitor` (the sketch's BAUD; arduino-mk cannot read it from the
# sketch, which names a constant, not a number).
MONITOR_BAUDRATE = 250000

# Debian's core (arduino-core-avr 1.8.x) with its avr-gcc 5.4 and avr-libc:
# - avr-libc's <float.h> has no DECIMAL_DIG, which the core's WString.cpp
#   uses (String's FLT/DBL_MAX_DECIMAL_PLACES, the most decimals of a
#   number turned into a String, and with them its buffer): without it the
#   core does not compile. 17 is the figure of a 64-bit double, generous for
#   the AVR's 32-bit one; the sketch makes no String.
# - The C++ flags are the Arduino IDE's (platform.txt): C++11, no
#   thread-safe statics, link-time optimisation. They are arduino-mk's own
#   default for this compiler, written out so as not to depend on its version
#   check: -fno-threadsafe-statics matters, as without it the sketch's
#   function-local statics (loop()'s schedule) call __cxa_guard_acquire and
#   __cxa_guard_release, which the AVR toolchain does not provide, and the
#   link fails (one thread on an AVR: no guard is needed). Without -flto the
#   build also works, 794 bytes larger in flash.
CPPFLAGS += -DDECIMAL_DIG=17
CXXFLAGS_STD = -std=gnu++11 -fno-threadsafe-statics -flto

include /usr/share/arduino/Arduino.mk
