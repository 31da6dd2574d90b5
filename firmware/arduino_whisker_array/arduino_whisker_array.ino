// arduino_whisker_array: read a whisker array of TLE493D-W2B6 A0 3D Hall
// sensors behind a TCA9548A I2C mux and stream the flowshadow serial line
// protocol, version 1 (see src/sensor/serial.rs in flowshadow).
//
// Not yet run on hardware. It builds with `make -C firmware` (Debian's
// arduino-mk), and tests/firmware.rs runs it on the host against the
// simulated sensors of the flowshadow tests. See ../README.md.
//
// Wiring: SDA/SCL of the board to the TCA9548A (address 0x70, A0..A2 low);
// each whisker's sensor on its own mux channel (CHANNEL[] below); 3.3 V
// sensors need 3.3 V pull-ups (a 5 V Uno needs a level shifter or a 3.3 V
// bus).
//
// Sensor configuration (the same as the flowshadow driver, see
// src/sensor/tle493d.rs): master-controlled mode, ADC trigger on read after
// register 0x05, 1-byte read protocol, interrupt off, collision avoidance
// off (no SCL pulses, no clock stretching), full range, temperature on.

#include <Wire.h>

// ---- settings --------------------------------------------------------------
static const uint32_t BAUD = 250000;      // exact on a 16 MHz AVR
static const uint16_t FRAME_RATE_HZ = 200; // frames per second
static const uint8_t N_WHISKERS = 4;
static const uint8_t WHISKER_ID[N_WHISKERS] = {1, 2, 3, 4};
static const uint8_t CHANNEL[N_WHISKERS] = {0, 1, 2, 3};
static const uint8_t MUX_ADDR = 0x70;
static const uint8_t SENSOR_ADDR = 0x35;
static const long UT_PER_LSB = 130;       // full range: 0.13 mT/LSB
static const uint8_t REINIT_AFTER = 3;     // consecutive failures
static const uint8_t STUCK_LIMIT = 2;      // unchanged frame counters
// A status line ($FSS) about a whisker, or the device, is said when its text
// is not the last one said about it, and otherwise again only once this long
// has passed since. A whisker that keeps failing tries again every frame:
// said every frame, its status alone would be over 5,000 bytes/s, and two
// such whiskers overrun 250000 baud. The frames still carry <id>:- every
// frame (so a whisker that comes back and fails the same way again within
// the second is seen there, not in a status line).
static const uint32_t STATUS_REPEAT_MS = 1000;
static const char FIRMWARE[] = "arduino_whisker_array 0.1.0";

// ---- registers (TLE493D-W2B6 user manual, "Register map") -------------------
static const uint8_t REG_DIAG = 0x06;
static const uint8_t REG_CONFIG = 0x10;
static const uint8_t REG_MOD1 = 0x11;
static const uint8_t REG_RESERVED = 0x12;
static const uint8_t REG_MOD2 = 0x13;
static const uint8_t MAP_LEN = 23;
static const uint8_t SAMPLE_LEN = 7;
// MOD1: IICadr 00 | PR 1 (1-byte read) | CA 1 | INT 1 | MODE 01 (MCM).
static const uint8_t MOD1_BITS = 0x1D;
// Config: DT 0 | AM 0 | TRIG 10 (after reg 05h) | X2 0 | TL_mag 00.
static const uint8_t CONFIG_BITS = 0x20;
static const uint8_t DIAG_P = 0x80, DIAG_FF = 0x40, DIAG_CF = 0x20, DIAG_T = 0x10;
static const uint8_t DIAG_PD3 = 0x08, DIAG_PD0 = 0x04, DIAG_FRM = 0x03;

struct Whisker {
  bool configured;
  uint8_t lastFrame;
  uint8_t sameFrame;
  uint8_t failures;
  long b[3];  // microtesla
  bool ok;
};
static Whisker whiskers[N_WHISKERS];

// The last status said about each whisker, and about the device (the last
// slot): its text (NULL: none yet) and millis() then.
struct Said {
  const char *text;
  uint32_t atMs;
};
static Said said[N_WHISKERS + 1];
static uint32_t seq = 0;

// ---- line output -------------------------------------------------------------
static char line[160];
static uint8_t len = 0;

static void put(char c) {
  if (len < sizeof(line) - 6) line[len++] = c;
}
static void putStr(const char *s) {
  while (*s) put(*s++);
}
static void putLong(long v) {
  char tmp[12];
  uint8_t n = 0;
  unsigned long u = v < 0 ? (unsigned long)(-(v + 1)) + 1 : (unsigned long)v;
  if (v < 0) put('-');
  do {
    tmp[n++] = '0' + (u % 10);
    u /= 10;
  } while (u);
  while (n) put(tmp[--n]);
}
static void putULong(unsigned long u) {
  char tmp[12];
  uint8_t n = 0;
  do {
    tmp[n++] = '0' + (u % 10);
    u /= 10;
  } while (u);
  while (n) put(tmp[--n]);
}
static void begin() {
  len = 0;
  put('$');
}
static void finish() {
  static const char HEX_DIGITS[] = "0123456789ABCDEF";
  uint8_t x = 0;
  for (uint8_t i = 1; i < len; i++) x ^= (uint8_t)line[i];
  line[len++] = '*';
  line[len++] = HEX_DIGITS[x >> 4];
  line[len++] = HEX_DIGITS[x & 0x0F];
  line[len++] = '\r';
  line[len++] = '\n';
  Serial.write((const uint8_t *)line, len);
}

static void hello() {
  begin();
  putStr("FSH,1,");
  putStr(FIRMWARE);
  put(',');
  putULong(N_WHISKERS);
  finish();
}

// A status line about whisker `index` (-1: the device), unless the same
// text was said about it less than STATUS_REPEAT_MS ago.
static void status(int8_t index, const char *text) {
  Said &last = said[index < 0 ? N_WHISKERS : index];
  uint32_t now = millis();
  if (last.text && strcmp(last.text, text) == 0 && now - last.atMs < STATUS_REPEAT_MS) return;
  last.text = text;
  last.atMs = now;
  begin();
  putStr("FSS,");
  if (index < 0) put('-');
  else putULong(WHISKER_ID[index]);
  put(',');
  putStr(text);
  finish();
}

// ---- bus ---------------------------------------------------------------------
static bool muxSelect(uint8_t ch) {
  Wire.beginTransmission(MUX_ADDR);
  Wire.write((uint8_t)(1 << ch));
  return Wire.endTransmission() == 0;
}

static bool writeBytes(const uint8_t *b, uint8_t n) {
  Wire.beginTransmission(SENSOR_ADDR);
  Wire.write(b, n);
  return Wire.endTransmission() == 0;
}

// 1-byte read protocol: reads start at register 0x00.
static bool readBytes(uint8_t *b, uint8_t n) {
  if (Wire.requestFrom(SENSOR_ADDR, n) != n) return false;
  for (uint8_t i = 0; i < n; i++) b[i] = Wire.read();
  return true;
}

static uint8_t ones(uint8_t v) {
  uint8_t n = 0;
  while (v) {
    n += v & 1;
    v >>= 1;
  }
  return n;
}

// FP: odd parity over MOD1 and MOD2's PRD bits (7:5).
static uint8_t withFuseParity(uint8_t mod1, uint8_t mod2) {
  uint8_t n = ones(mod1 & 0x7F) + ones(mod2 & 0xE0);
  return (mod1 & 0x7F) | ((n % 2 == 0) ? 0x80 : 0x00);
}

// CP: odd parity over 0x07..0x10 without WA, TST, PH (and CP).
static uint8_t withConfigParity(const uint8_t *map, uint8_t config) {
  uint8_t n = 0;
  for (uint8_t r = 0x07; r <= 0x0C; r++) n += ones(map[r]);
  n += ones(map[0x0D] & 0x7F) + ones(map[0x0E] & 0x3F) + ones(map[0x0F] & 0x3F);
  n += ones(config & 0xFE);
  return (config & 0xFE) | ((n % 2 == 0) ? 0x01 : 0x00);
}

static bool allFF(const uint8_t *b, uint8_t n) {
  for (uint8_t i = 0; i < n; i++)
    if (b[i] != 0xFF) return false;
  return true;
}

// The configuration sequence of the flowshadow driver: MOD1 twice (the first
// write after power-up may be ignored), read the map, one burst of Config,
// MOD1, reserved (as read), MOD2, read back and verify.
static bool configure(uint8_t i) {
  uint8_t map[MAP_LEN];
  for (uint8_t attempt = 0; attempt < 3; attempt++) {
    uint8_t mod1 = withFuseParity(MOD1_BITS, 0x00);
    uint8_t w1[2] = {REG_MOD1, mod1};
    writeBytes(w1, 2);
    if (!writeBytes(w1, 2)) {
      status(i, "no ACK at 0x35");
      return false;
    }
    if (!readBytes(map, MAP_LEN) || allFF(map, MAP_LEN)) continue;
    if (map[REG_MOD1] != mod1) continue;
    uint8_t mod2 = map[REG_MOD2] & 0x1F;
    mod1 = withFuseParity(MOD1_BITS, mod2);
    uint8_t config = withConfigParity(map, CONFIG_BITS);
    uint8_t reserved = map[REG_RESERVED];
    uint8_t burst[5] = {REG_CONFIG, config, mod1, reserved, mod2};
    if (!writeBytes(burst, 5)) continue;
    if (!readBytes(map, MAP_LEN)) continue;
    if (map[REG_CONFIG] != config || map[REG_MOD1] != mod1 || map[REG_RESERVED] != reserved ||
        map[REG_MOD2] != mod2)
      continue;
    uint8_t diag = map[REG_DIAG];
    if (!(diag & DIAG_FF) || !(diag & DIAG_CF)) continue;
    whiskers[i].lastFrame = diag & DIAG_FRM;
    whiskers[i].sameFrame = 0;
    whiskers[i].configured = true;
    return true;
  }
  status(i, "configuration write not taken");
  return false;
}

static int16_t b12(uint8_t msb, uint8_t nibble) {
  return (int16_t)((int16_t)(int8_t)msb * 16) | (nibble & 0x0F);
}

// One checked sample of whisker i into whiskers[i].b; false if none.
static bool readWhisker(uint8_t i) {
  Whisker &w = whiskers[i];
  if (!muxSelect(CHANNEL[i])) {
    status(-1, "no ACK from the mux at 0x70");
    return false;
  }
  if (!w.configured && !configure(i)) return false;
  uint8_t s[SAMPLE_LEN];
  if (!readBytes(s, SAMPLE_LEN)) {
    w.configured = false;
    return false;
  }
  if (allFF(s, SAMPLE_LEN)) {
    w.configured = false;
    return false;
  }
  uint8_t n = 0;
  for (uint8_t k = 0; k < 6; k++) n += ones(s[k]);
  if (s[REG_DIAG] & DIAG_P) n++;
  if (n % 2 == 0) return false;  // bus parity
  uint8_t diag = s[REG_DIAG];
  if ((diag & DIAG_T) || !(diag & DIAG_FF) || !(diag & DIAG_CF)) {
    w.configured = false;
    return false;
  }
  int16_t bx = b12(s[0], s[4] >> 4);
  int16_t by = b12(s[1], s[4] & 0x0F);
  int16_t bz = b12(s[2], s[5] & 0x0F);
  if (bx == -2048 && by == -2048 && bz == -2048) {
    w.configured = false;
    return false;
  }
  if (!(diag & DIAG_PD0) || !(diag & DIAG_PD3)) return false;
  uint8_t frm = diag & DIAG_FRM;
  if (frm == w.lastFrame) {
    if (++w.sameFrame >= STUCK_LIMIT) {
      status(i, "ADC hang-up: configuring again");
      w.configured = false;
    }
    return false;
  }
  w.sameFrame = 0;
  w.lastFrame = frm;
  w.b[0] = (long)bx * UT_PER_LSB;
  w.b[1] = (long)by * UT_PER_LSB;
  w.b[2] = (long)bz * UT_PER_LSB;
  return true;
}

void setup() {
  Serial.begin(BAUD);
  Wire.begin();
  Wire.setClock(400000);
#if defined(WIRE_HAS_TIMEOUT)
  Wire.setWireTimeout(3000, true);  // never hang on a stuck bus
#endif
  hello();
  for (uint8_t i = 0; i < N_WHISKERS; i++) {
    whiskers[i].configured = false;
    whiskers[i].failures = 0;
    if (muxSelect(CHANNEL[i])) configure(i);
    else status(-1, "no ACK from the mux at 0x70");
  }
}

void loop() {
  static const uint32_t period = 1000000UL / FRAME_RATE_HZ;
  static uint32_t next = micros();
  static uint32_t lastHello = millis();
  if ((int32_t)(micros() - next) < 0) return;
  next += period;
  if ((int32_t)(micros() - next) > (int32_t)period) next = micros();  // fell behind

  uint32_t t = micros();
  for (uint8_t i = 0; i < N_WHISKERS; i++) {
    whiskers[i].ok = readWhisker(i);
    if (whiskers[i].ok) {
      whiskers[i].failures = 0;
    } else if (++whiskers[i].failures >= REINIT_AFTER) {
      whiskers[i].configured = false;
      whiskers[i].failures = 0;
    }
  }
  Wire.beginTransmission(MUX_ADDR);  // disconnect every channel
  Wire.write((uint8_t)0);
  Wire.endTransmission();

  begin();
  putStr("FSF,");
  putULong(seq++);
  put(',');
  putULong(t);
  for (uint8_t i = 0; i < N_WHISKERS; i++) {
    put(',');
    putULong(WHISKER_ID[i]);
    if (whiskers[i].ok) {
      for (uint8_t k = 0; k < 3; k++) {
        put(':');
        putLong(whiskers[i].b[k]);
      }
    } else {
      putStr(":-");
    }
  }
  finish();

  if (millis() - lastHello >= 10000UL) {
    lastHello = millis();
    hello();
  }
}
