// The host build's main() and the shim's implementation (Arduino.h, Wire.h).
//
//     host <start_us> <step_us> <loops>
//
// runs setup() at virtual time <start_us>, then loop() <loops> times, the
// clock moving <step_us> after each call. The sketch's Serial bytes go to
// stdout unchanged. The bus is the caller's: each transaction is one request
// line on stderr, answered by one line on stdin (numbers: time in decimal
// microseconds, addresses and bytes two hex digits, counts decimal):
//
//     serial <baud>                          Serial.begin(); no answer
//     i2c <now_us> w <addr> [<byte> ...]     answer: <endTransmission status>
//     i2c <now_us> r <addr> <count>          answer: [<byte> ...] (what came)
//
// Nothing else is written to stderr, so any other line there is a crash
// report (e.g. a sanitizer's).
#include <stdio.h>
#include <stdlib.h>

#include "Arduino.h"
#include "Wire.h"

HardwareSerial Serial;
TwoWire Wire;

static uint64_t now_us = 0;

uint32_t micros() { return (uint32_t)now_us; }
uint32_t millis() { return (uint32_t)(now_us / 1000); }

void HardwareSerial::begin(unsigned long baud) { fprintf(stderr, "serial %lu\n", baud); }

size_t HardwareSerial::write(uint8_t c) { return fwrite(&c, 1, 1, stdout); }

size_t HardwareSerial::write(const uint8_t *buffer, size_t size) {
  return fwrite(buffer, 1, size, stdout);
}

// One answer line from the caller; the caller gone ends the program.
static void answer(char *buf, size_t n) {
  fflush(stderr);
  if (!fgets(buf, (int)n, stdin)) {
    fprintf(stderr, "host: no answer on stdin\n");
    exit(3);
  }
}

void TwoWire::begin() {}
void TwoWire::setClock(uint32_t) {}
void TwoWire::setWireTimeout(uint32_t, bool) {}

void TwoWire::beginTransmission(uint8_t address) {
  tx_address_ = address;
  tx_len_ = 0;
  transmitting_ = true;
}

void TwoWire::beginTransmission(int address) { beginTransmission((uint8_t)address); }

size_t TwoWire::write(uint8_t b) {
  if (!transmitting_ || tx_len_ >= BUFFER_LENGTH) return 0;
  tx_[tx_len_++] = b;
  return 1;
}

size_t TwoWire::write(const uint8_t *b, size_t n) {
  size_t done = 0;
  while (done < n && write(b[done])) done++;
  return done;
}

uint8_t TwoWire::endTransmission() { return endTransmission(1); }

uint8_t TwoWire::endTransmission(uint8_t) {
  transmitting_ = false;
  fprintf(stderr, "i2c %llu w %02x", (unsigned long long)now_us, tx_address_);
  for (uint8_t i = 0; i < tx_len_; i++) fprintf(stderr, " %02x", tx_[i]);
  fprintf(stderr, "\n");
  char buf[64];
  answer(buf, sizeof buf);
  return (uint8_t)strtoul(buf, NULL, 10);
}

uint8_t TwoWire::requestFrom(uint8_t address, uint8_t quantity) {
  if (quantity > BUFFER_LENGTH) quantity = BUFFER_LENGTH;
  fprintf(stderr, "i2c %llu r %02x %u\n", (unsigned long long)now_us, address, quantity);
  char buf[4 * BUFFER_LENGTH + 8];
  answer(buf, sizeof buf);
  rx_len_ = 0;
  rx_pos_ = 0;
  char *p = buf;
  while (rx_len_ < quantity) {
    char *end;
    unsigned long v = strtoul(p, &end, 16);
    if (end == p) break;
    rx_[rx_len_++] = (uint8_t)v;
    p = end;
  }
  return rx_len_;
}

uint8_t TwoWire::requestFrom(int address, int quantity) {
  return requestFrom((uint8_t)address, (uint8_t)quantity);
}

int TwoWire::available() { return rx_len_ - rx_pos_; }

int TwoWire::read() { return rx_pos_ < rx_len_ ? rx_[rx_pos_++] : -1; }

int main(int argc, char **argv) {
  if (argc != 4) {
    fprintf(stderr, "usage: %s <start_us> <step_us> <loops>\n", argv[0]);
    return 2;
  }
  now_us = strtoull(argv[1], NULL, 10);
  uint64_t step = strtoull(argv[2], NULL, 10);
  uint64_t loops = strtoull(argv[3], NULL, 10);
  setup();
  for (uint64_t i = 0; i < loops; i++) {
    loop();
    now_us += step;
  }
  fflush(stdout);
  return 0;
}
