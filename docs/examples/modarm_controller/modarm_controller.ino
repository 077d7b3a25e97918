// modarm_controller.ino: a reference valve controller for the modarm line protocol,
// versions 1 and 2 (docs/protocol.md; the host side is modarm/hw/links/modarm/).
//
// What it does, exactly as modarm's emulated controller (modarm/hw/links/modarm/device.py):
//   * frames  $<seq>,<CMD>[,<arg>...]*<CC>\n  with CRC-8/SMBUS (poly 0x07, init 0);
//     lines up to 192 bytes (a version-2 SENSE reply needs them), longer ones dropped;
//   * HELLO,<version>,<watchdog_ms>  (version 1 or 2, watchdog 50..10000 ms): vents
//     everything, arms the watchdog, tares the IMU, answers
//     ACK,<version>,<channels>,<features>[,<inputs>...] (features P, R, S or "-");
//   * SET (on/off), PSET (kPa on a PWM pin), VENT, HB, READ (kPa from the pressure
//     transducers), SENSE (version 2: the inputs' newest readings, micros() timestamps);
//   * NAK,<reason> for CRC, SYNTAX, CMD, ARG, CHAN, NOHELLO, WDT;
//   * a watchdog that vents every valve when no valid frame came for watchdog_ms.
//
// Fill in the ASSUMPTIONS block for your board: pins, supply, transducer calibration,
// and readImu() for your IMU (the placeholder reports "no IMU"). It compiles for any
// Arduino core (AVR, SAMD, ESP32, Teensy); no library beyond the core.
#include <Arduino.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

// ------------------------------------------------------------------ ASSUMPTIONS
// Channel c drives VALVE_PINS[c] (channel = index, as the arm file's `channel:`).
const uint8_t VALVE_PINS[] = {2, 3, 4, 5, 6, 7, 8, 9};
// 1: a proportional valve on a PWM pin (an Uno's 3, 5, 6, 9, 10, 11) into a regulator
// whose 0-5 V input (RC-filtered) spans 0 to SUPPLY_KPA; 0: an on/off valve (HIGH =
// energised, LOW = vented).
const uint8_t VALVE_PROPORTIONAL[] = {0, 1, 0, 1, 0, 0, 0, 0};
const uint8_t CHANNELS = sizeof(VALVE_PINS) / sizeof(VALVE_PINS[0]);
const float SUPPLY_KPA = 400.0;          // an energised valve's pressure; PSET clips to it
// Pressure transducers: input A<n> reads analog pin ANALOG_PINS[n]; a transducer on
// channel c is the one with ANALOG_CHANNEL[n] == c (READ), -1: not a valve's.
// Calibration (the arm file's zero_counts, counts_per_mpa): a 0.5-4.5 V, 0-0.5 MPa part
// on a 10-bit ADC; replace by your sensor's.
const uint8_t ANALOG_PINS[] = {A0, A1};
const int8_t ANALOG_CHANNEL[] = {1, 3};
const uint8_t ANALOG_INPUTS = sizeof(ANALOG_PINS) / sizeof(ANALOG_PINS[0]);
const float ZERO_COUNTS = 102.3, COUNTS_PER_MPA = 818.4;
const long BAUD = 115200;

#ifndef MODARM_HOST_TEST   // (modarm's tests compile this file on a PC with an IMU of theirs)
const bool HAS_IMU = false;              // true once readImu() reads your IMU

// The IMU's orientation (unit quaternion w, x, y, z, any reference) and its angular rate
// about x, y, z in deg/s, and micros() when it was measured. Return false when no new
// sample could be read (the last one is reported again, older).
bool readImu(float q[4], float rate_dps[3], unsigned long *measured_us) {
  (void)q; (void)rate_dps; (void)measured_us;
  return false;                          // placeholder: fill in for your IMU
}
#endif

// ------------------------------------------------------------------ protocol constants
const uint8_t MAX_VERSION = 2;
const size_t MAX_LINE = 192;             // bytes, '$' to '\n' (version 1 sends <= 96)
const unsigned long MIN_WATCHDOG_MS = 50, MAX_WATCHDOG_MS = 10000;
// command table: the host's commands (lineproto.COMMANDS)
const char *const COMMANDS[] = {"HELLO", "SET", "PSET", "VENT", "HB", "READ", "SENSE"};
// the reasons of a NAK
const char *const NAK_CRC = "CRC", *const NAK_SYNTAX = "SYNTAX", *const NAK_CMD = "CMD",
           *const NAK_ARG = "ARG", *const NAK_CHAN = "CHAN", *const NAK_NOHELLO = "NOHELLO",
           *const NAK_WDT = "WDT";
// decimals of each value on the wire: an IMU's w x y z (5) and rates (2), counts (0)
const uint8_t IMU_DECIMALS[7] = {5, 5, 5, 5, 2, 2, 2};
const uint8_t ANALOG_DECIMALS = 0;
const uint8_t MAX_ARGS = 64;

// ------------------------------------------------------------------ state
char line[MAX_LINE + 1];
size_t line_len = 0;
bool overflow = false;
bool session = false, tripped = false;
uint8_t version = 1;
unsigned long watchdog_ms = 500, last_valid_ms = 0;
float setpoint_kpa[sizeof(VALVE_PINS)];
float tare[4] = {1, 0, 0, 0};            // the IMU's orientation at HELLO
float imu_q[4] = {1, 0, 0, 0}, imu_rate[3] = {0, 0, 0};
unsigned long imu_us = 0;
bool imu_valid = false;

// ------------------------------------------------------------------ CRC-8/SMBUS
uint8_t crc8(const uint8_t *p, size_t n) {
  uint8_t crc = 0;
  while (n--) {
    crc ^= *p++;
    for (int i = 0; i < 8; i++)
      crc = (crc & 0x80) ? (uint8_t)((crc << 1) ^ 0x07) : (uint8_t)(crc << 1);
  }
  return crc;
}

// ------------------------------------------------------------------ replies
char reply[MAX_LINE + 1];
size_t reply_len = 0;

void replyStart(int seq) {               // "<seq>", then ",<field>"... then replySend()
  reply_len = snprintf(reply, sizeof(reply), "%d", seq);
}

void replyField(const char *field) {
  size_t n = strlen(field);
  if (reply_len + 1 + n < sizeof(reply) - 5) {
    reply[reply_len++] = ',';
    memcpy(reply + reply_len, field, n);
    reply_len += n;
    reply[reply_len] = 0;
  }
}

// A value with `decimals` decimals, as Python's f"{v:.{decimals}f}" ("nan" when not finite).
void replyValue(float v, uint8_t decimals) {
  char buf[24];
  if (!isfinite(v)) {
    replyField("nan");
    return;
  }
  double scale = 1;
  for (uint8_t i = 0; i < decimals; i++) scale *= 10;
  double r = floor(fabs((double)v) * scale + 0.5);   // round half up in magnitude
  bool negative = v < 0 && r > 0;
  unsigned long whole = (unsigned long)(r / scale);
  unsigned long frac = (unsigned long)(r - (double)whole * scale);
  if (decimals == 0)
    snprintf(buf, sizeof(buf), "%s%lu", negative ? "-" : "", whole);
  else
    snprintf(buf, sizeof(buf), "%s%lu.%0*lu", negative ? "-" : "", whole, (int)decimals, frac);
  replyField(buf);
}

void replyUnsigned(unsigned long v) {
  char buf[12];
  snprintf(buf, sizeof(buf), "%lu", v);
  replyField(buf);
}

void replySend() {
  char tail[6];
  snprintf(tail, sizeof(tail), "*%02X\n", crc8((const uint8_t *)reply, reply_len));
  Serial.write('$');
  Serial.write((const uint8_t *)reply, reply_len);
  Serial.write((const uint8_t *)tail, 4);
}

void ack(int seq) { replyStart(seq); replyField("ACK"); replySend(); }

void nak(int seq, const char *reason) {
  replyStart(seq); replyField("NAK"); replyField(reason); replySend();
}

// ------------------------------------------------------------------ valves
void writeValve(uint8_t ch) {
  float kpa = setpoint_kpa[ch];
  if (VALVE_PROPORTIONAL[ch])
    analogWrite(VALVE_PINS[ch], (int)(255.0 * (kpa > SUPPLY_KPA ? SUPPLY_KPA : kpa) / SUPPLY_KPA + 0.5));
  else
    digitalWrite(VALVE_PINS[ch], kpa > 0 ? HIGH : LOW);
}

void ventAll() {
  for (uint8_t ch = 0; ch < CHANNELS; ch++) {
    setpoint_kpa[ch] = 0;
    writeValve(ch);
  }
}

// ------------------------------------------------------------------ sensors
// q_rel = conj(tare) * q: the orientation relative to the pose at HELLO
void relative(const float t[4], const float q[4], float out[4]) {
  float w = t[0], x = -t[1], y = -t[2], z = -t[3];
  out[0] = w * q[0] - x * q[1] - y * q[2] - z * q[3];
  out[1] = w * q[1] + x * q[0] + y * q[3] - z * q[2];
  out[2] = w * q[2] - x * q[3] + y * q[0] + z * q[1];
  out[3] = w * q[3] + x * q[2] - y * q[1] + z * q[0];
}

void sampleImu() {
  float q[4], rate[3];
  unsigned long at;
  if (HAS_IMU && readImu(q, rate, &at)) {
    memcpy(imu_q, q, sizeof(q));
    memcpy(imu_rate, rate, sizeof(rate));
    imu_us = at;
    imu_valid = true;
  }
}

float channelKpa(uint8_t ch) {           // READ: the transducer on channel ch, kPa
  for (uint8_t n = 0; n < ANALOG_INPUTS; n++)
    if (ANALOG_CHANNEL[n] == (int8_t)ch)
      return 1000.0 * (analogRead(ANALOG_PINS[n]) - ZERO_COUNTS) / COUNTS_PER_MPA;
  return 0.0;                            // no transducer: the set-point's 0 when vented
}

bool readback() {
  for (uint8_t n = 0; n < ANALOG_INPUTS; n++)
    if (ANALOG_CHANNEL[n] >= 0) return true;
  return false;
}

bool proportional() {
  for (uint8_t ch = 0; ch < CHANNELS; ch++)
    if (VALVE_PROPORTIONAL[ch]) return true;
  return false;
}

// an input of this controller: "I0" (the IMU) or "A<n>"; -1 = not one
int inputIndex(const char *name) {
  if (HAS_IMU && strcmp(name, "I0") == 0) return 100;
  if (name[0] == 'A' && name[1] >= '0' && name[1] <= '9') {
    int n = atoi(name + 1);
    char canonical[5];
    snprintf(canonical, sizeof(canonical), "A%d", n);
    if (strcmp(canonical, name) == 0 && n < ANALOG_INPUTS) return n;
  }
  return -1;
}

// One input of a SENSE reply: <input>,<age_us>,<values...>
void replyReading(const char *name, unsigned long now_us) {
  int k = inputIndex(name);
  replyField(name);
  if (k == 100) {
    float q[4];
    relative(tare, imu_q, q);
    replyUnsigned(now_us - imu_us);      // unsigned: right across the micros() wrap
    for (uint8_t i = 0; i < 4; i++) replyValue(q[i], IMU_DECIMALS[i]);
    for (uint8_t i = 0; i < 3; i++) replyValue(imu_rate[i], IMU_DECIMALS[4 + i]);
  } else {
    unsigned long at = micros();
    int counts = analogRead(ANALOG_PINS[k]);
    replyUnsigned(now_us - at > 0x7FFFFFFFUL ? 0 : now_us - at);   // sampled now: age 0
    replyValue((float)counts, ANALOG_DECIMALS);
  }
}

// ------------------------------------------------------------------ frames
bool isToken(const char *s) {            // A-Z a-z 0-9 . + -
  if (!*s) return false;
  for (; *s; s++)
    if (!(isalnum((unsigned char)*s) || *s == '.' || *s == '+' || *s == '-')) return false;
  return true;
}

bool isCommand(const char *s) {
  if (!*s) return false;
  for (; *s; s++)
    if (*s < 'A' || *s > 'Z') return false;
  return true;
}

// the seq of a field, or -1: decimal 0..255, no leading zeros
int parseSeq(const char *s) {
  size_t n = strlen(s);
  if (n == 0 || n > 3 || (n > 1 && s[0] == '0')) return -1;
  for (size_t i = 0; i < n; i++)
    if (!isdigit((unsigned char)s[i])) return -1;
  int v = atoi(s);
  return v <= 255 ? v : -1;
}

// a whole number as the host's int() reads it: [+-]digits
bool parseInteger(const char *s, long *out) {
  const char *p = (*s == '+' || *s == '-') ? s + 1 : s;
  if (!*p) return false;
  for (const char *q = p; *q; q++)
    if (!isdigit((unsigned char)*q)) return false;
  *out = strtol(s, NULL, 10);
  return true;
}

// a finite decimal number (no hex: strtod would read "0x10")
bool parseNumber(const char *s, float *out) {
  if (strchr(s, 'x') || strchr(s, 'X')) return false;
  char *end;
  double v = strtod(s, &end);
  if (end == s || *end != 0 || !isfinite(v)) return false;
  *out = (float)v;
  return true;
}

void execute(int seq, const char *cmd, char **args, uint8_t nargs);

void handleLine(char *text, size_t n) {
  if (n && text[n - 1] == '\r') text[--n] = 0;        // one '\r' before '\n' is ignored
  if (n < 4 || text[0] != '$' || text[n - 3] != '*') return;   // no frame: no reply
  char *body = text + 1;
  size_t body_len = n - 4;
  char *check = text + n - 2;
  text[n - 3] = 0;
  // the seq, for a NAK, before anything else
  char first[4] = {0};
  size_t i = 0;
  while (i < body_len && i < 3 && body[i] != ',') { first[i] = body[i]; i++; }
  int seq = (i < body_len && body[i] == ',') || i == body_len ? parseSeq(first) : -1;
  bool hex = true;
  for (int k = 0; k < 2; k++)
    if (!((check[k] >= '0' && check[k] <= '9') || (check[k] >= 'A' && check[k] <= 'F'))) hex = false;
  if (!hex) { if (seq >= 0) nak(seq, NAK_SYNTAX); return; }
  if (crc8((const uint8_t *)body, body_len) != (uint8_t)strtoul(check, NULL, 16)) {
    if (seq >= 0) nak(seq, NAK_CRC);
    return;
  }
  char *fields[MAX_ARGS + 2];
  uint8_t nf = 0;
  char *p = body;
  fields[nf++] = p;
  for (; *p; p++)
    if (*p == ',') {
      *p = 0;
      if (nf >= MAX_ARGS + 2) { if (seq >= 0) nak(seq, NAK_SYNTAX); return; }
      fields[nf++] = p + 1;
    }
  if (seq < 0 || nf < 2 || !isCommand(fields[1])) { if (seq >= 0) nak(seq, NAK_SYNTAX); return; }
  for (uint8_t k = 2; k < nf; k++)
    if (!isToken(fields[k])) { nak(seq, NAK_SYNTAX); return; }
  last_valid_ms = millis();              // any valid frame feeds the watchdog
  execute(seq, fields[1], fields + 2, nf - 2);
}

void execute(int seq, const char *cmd, char **args, uint8_t nargs) {
  if (strcmp(cmd, "HELLO") == 0) {
    long v, wd;
    if (nargs < 2 || !parseInteger(args[0], &v) || !parseInteger(args[1], &wd)
        || v < 1 || v > MAX_VERSION || wd < (long)MIN_WATCHDOG_MS || wd > (long)MAX_WATCHDOG_MS) {
      nak(seq, NAK_ARG);
      return;
    }
    ventAll();
    version = (uint8_t)v;
    watchdog_ms = wd;
    session = true;
    tripped = false;
    sampleImu();
    memcpy(tare, imu_q, sizeof(tare));   // orientation relative to the pose at HELLO
    char features[5] = {0};
    uint8_t nfeat = 0;
    if (proportional()) features[nfeat++] = 'P';
    if (readback()) features[nfeat++] = 'R';
    bool inputs = version >= 2 && (HAS_IMU || ANALOG_INPUTS > 0);
    if (inputs) features[nfeat++] = 'S';
    replyStart(seq); replyField("ACK");
    replyUnsigned(version); replyUnsigned(CHANNELS); replyField(nfeat ? features : "-");
    if (inputs) {
      if (HAS_IMU) replyField("I0");
      for (uint8_t n = 0; n < ANALOG_INPUTS; n++) {
        char name[5];
        snprintf(name, sizeof(name), "A%u", n);
        replyField(name);
      }
    }
    replySend();
    return;
  }
  if (strcmp(cmd, "SENSE") == 0) {
    if (version < 2) { nak(seq, NAK_CMD); return; }
    if (!session) { nak(seq, tripped ? NAK_WDT : NAK_NOHELLO); return; }
    for (uint8_t k = 0; k < nargs; k++)
      if (inputIndex(args[k]) < 0) { nak(seq, NAK_ARG); return; }
    sampleImu();
    unsigned long now_us = micros();
    replyStart(seq); replyField("ACK"); replyUnsigned(now_us);
    if (nargs == 0) {                    // no args: every input
      if (HAS_IMU) replyReading("I0", now_us);
      for (uint8_t n = 0; n < ANALOG_INPUTS; n++) {
        char name[5];
        snprintf(name, sizeof(name), "A%u", n);
        replyReading(name, now_us);
      }
    } else {
      for (uint8_t k = 0; k < nargs; k++) replyReading(args[k], now_us);
    }
    replySend();
    return;
  }
  if (strcmp(cmd, "VENT") == 0) { ventAll(); ack(seq); return; }
  if (strcmp(cmd, "READ") == 0) {
    if (!readback()) { nak(seq, NAK_CMD); return; }
    long ch;
    for (uint8_t k = 0; k < nargs; k++)
      if (!parseInteger(args[k], &ch)) { nak(seq, NAK_ARG); return; }
    for (uint8_t k = 0; k < nargs; k++)
      if (strtol(args[k], NULL, 10) < 0 || strtol(args[k], NULL, 10) >= CHANNELS) {
        nak(seq, NAK_CHAN);
        return;
      }
    replyStart(seq); replyField("ACK");
    uint8_t n = nargs ? nargs : CHANNELS;
    for (uint8_t k = 0; k < n; k++) {
      uint8_t c = nargs ? (uint8_t)strtol(args[k], NULL, 10) : k;
      replyUnsigned(c);
      replyValue(channelKpa(c), 1);
    }
    replySend();
    return;
  }
  bool set = strcmp(cmd, "SET") == 0, pset = strcmp(cmd, "PSET") == 0;
  if (!set && !pset && strcmp(cmd, "HB") != 0) { nak(seq, NAK_CMD); return; }
  if (pset && !proportional()) { nak(seq, NAK_CMD); return; }
  if (!session) { nak(seq, tripped ? NAK_WDT : NAK_NOHELLO); return; }
  if (!set && !pset) { ack(seq); return; }                      // HB
  if (nargs == 0 || nargs % 2) { nak(seq, NAK_ARG); return; }
  float values[MAX_ARGS / 2];
  long chans[MAX_ARGS / 2];
  // all pairs checked before any is applied, in the host's order: numbers, channels, values
  for (uint8_t k = 0; k < nargs; k += 2)
    if (!parseInteger(args[k], &chans[k / 2]) || !parseNumber(args[k + 1], &values[k / 2])) {
      nak(seq, NAK_ARG);
      return;
    }
  for (uint8_t k = 0; k < nargs / 2; k++)
    if (chans[k] < 0 || chans[k] >= CHANNELS) { nak(seq, NAK_CHAN); return; }
  for (uint8_t k = 0; k < nargs / 2; k++)
    if ((set && values[k] != 0.0 && values[k] != 1.0) || (pset && values[k] < 0)) {
      nak(seq, NAK_ARG);
      return;
    }
  for (uint8_t k = 0; k < nargs / 2; k++) {                     // a frame applies whole
    uint8_t ch = (uint8_t)chans[k];
    setpoint_kpa[ch] = set ? values[k] * SUPPLY_KPA
                           : (values[k] < SUPPLY_KPA ? values[k] : SUPPLY_KPA);
    writeValve(ch);
  }
  ack(seq);
}

// ------------------------------------------------------------------ setup and loop
void setup() {
  for (uint8_t ch = 0; ch < CHANNELS; ch++) {   // before anything else: every valve LOW
    pinMode(VALVE_PINS[ch], OUTPUT);
    digitalWrite(VALVE_PINS[ch], LOW);
  }
  ventAll();
  Serial.begin(BAUD);
}

void loop() {
  while (Serial.available() > 0) {
    int c = Serial.read();
    if (c < 0) break;
    if (c == '\n') {
      if (!overflow) {
        line[line_len] = 0;
        handleLine(line, line_len);
      }
      line_len = 0;
      overflow = false;
    } else if (line_len >= MAX_LINE - 1) {   // longer than MAX_LINE with its '\n': dropped
      overflow = true;
      line_len = 0;
    } else if (!overflow) {
      line[line_len++] = (char)c;
    }
  }
  if (session && millis() - last_valid_ms > watchdog_ms) {   // the host fell silent
    ventAll();
    session = false;
    tripped = true;
  }
  sampleImu();
}
