// Host shim of the Arduino Wire library (the TwoWire calls the sketch
// makes): every transaction goes to the test that runs the host build, which
// answers from its simulated bus (see host.cpp for the exchange).
//
// Return values are those of the AVR Wire: endTransmission() 0 on success, 2
// for a NACK of the address, 3 of data, 4 for another error; requestFrom()
// the number of bytes received (0 after a NACK), at most BUFFER_LENGTH.
#ifndef FLOWSHADOW_HOST_WIRE_H
#define FLOWSHADOW_HOST_WIRE_H

#include "Arduino.h"

#define BUFFER_LENGTH 32
// The newer AVR cores' Wire has setWireTimeout(); declared here so that the
// host build compiles the sketch's call of it.
#define WIRE_HAS_TIMEOUT 1

class TwoWire {
 public:
  void begin();
  void setClock(uint32_t hz);
  void setWireTimeout(uint32_t timeout_us = 25000, bool reset_with_timeout = false);
  void beginTransmission(uint8_t address);
  void beginTransmission(int address);
  size_t write(uint8_t b);
  size_t write(const uint8_t *b, size_t n);
  uint8_t endTransmission();
  uint8_t endTransmission(uint8_t send_stop);
  uint8_t requestFrom(uint8_t address, uint8_t quantity);
  uint8_t requestFrom(int address, int quantity);
  int available();
  int read();

 private:
  uint8_t tx_address_ = 0;
  uint8_t tx_[BUFFER_LENGTH] = {};
  uint8_t tx_len_ = 0;
  bool transmitting_ = false;
  uint8_t rx_[BUFFER_LENGTH] = {};
  uint8_t rx_len_ = 0;
  uint8_t rx_pos_ = 0;
};

extern TwoWire Wire;

#endif
