"""An emulated StandardFirmata 2.5 board (``modarm emulate --protocol firmata``).

It answers the version, firmware, capability and analog-mapping queries, tracks pin
modes, pin levels and PWM duties (a HIGH output pin is an energised valve, a PWM pin a
proportional one) and, like StandardFirmata, has no watchdog.  It reports the analog
channels the host enabled (``REPORT_ANALOG``) every sampling interval
(``SAMPLING_INTERVAL``, StandardFirmata's default 19 ms).

With a plant behind it (``modarm emulate --plant ARM.yaml``,
:class:`modarm.hw.device.DevicePlant`) its pins drive the simulated arm: an OUTPUT pin
HIGH is its valve at the supply, a PWM pin's duty ``d`` a set-point of ``d/255`` of the
full scale (the plant's supply: a proportional regulator whose input spans 0 to the
supply, the host link's default ``pwm_full_scale_mpa``).  Its analog channels read the
plant's pressure sensors (ADC counts), and it answers modarm's sysex
(:data:`~modarm.hw.links.firmata.codec.MODARM_SYSEX`) with the plant's other inputs (an
IMU, a length, the truth ``T0``), pushed as readings with its ``micros()``.  Without a
plant it is a plain StandardFirmata: its analog channels read 0 and it ignores modarm's
sysex, as StandardFirmata ignores every sysex it does not know.

The board samples its analog channels on the plant's ticks: a tick's counts are pushed as
soon as the tick is computed (once the host's valve commands for it have come, or a little
before half a tick ahead of its time), at most once per sampling interval, so that a host
ticking on the same grid has them at its tick as an in-process run has its sensors'.  A
reading that the plant did not renew since the last report (a silent sensor) is not
pushed again.  Its modarm inputs answer the host's ``G`` at once, as the modarm
controller answers ``SENSE`` (the tick that is due is computed first).
"""
from __future__ import annotations

from typing import Iterator

from modarm.hw.device import Device, DeviceEvent
from modarm.hw.links.firmata import codec as fm

FIRMATA_VERSION = (2, 5)
FIRMATA_FIRMWARE = "StandardFirmata.ino"
#: StandardFirmata's sampling interval until the host sets one, and its shortest, ms
DEFAULT_SAMPLING_MS = 19
MIN_SAMPLING_MS = 1
#: an energised on/off pin's set-point without a plant to say its supply, kPa
_ON_KPA = 400.0
#: without a command since the last tick, the next tick is computed this many ticks before
#: the plant would on its own (half a tick before its time): its report must reach a host
#: ticking on the same grid before that tick, past the emulator loop's wake-up and the
#: tick's own computing
_LEAD_TICKS = 0.2


class FirmataBoard(Device):
    """StandardFirmata's behaviour for the messages modarm uses (module docstring).

    Parameters
    ----------
    channels : int
        Digital pins ``0 .. channels-1`` exist (default 20, an Uno: PWM on 3, 5, 6, 9, 10
        and 11, A0..A5 on pins 14..19; 70: a Mega 2560).
    """

    default_channels = 20

    def __init__(self, channels: int = default_channels):
        super().__init__(channels)
        self.modes: dict[int, int] = {}
        self.levels: dict[int, int] = {}
        self.duties: dict[int, int] = {}
        _, pwm, analog = fm.board_layout(channels)
        self.pwm_pins = frozenset(pwm or ())
        self.analog_pins = analog                    # channel -> pin
        self.reporting: set[int] = set()             # analog channels pushed
        self.sampling_s = DEFAULT_SAMPLING_MS / 1000
        self._parser = fm.FirmataParser(from_host=True)
        self._pushed: list[bytes] = []
        self._next_sample: float | None = None       # without a plant: own clock
        self._sampled: float | None = None           # plant time of the last report
        self._reported: dict[str, float] = {}        # input -> measured time last pushed
        self._moved = False                          # a valve was energised this session
        self._asked = False                          # the host asked for modarm readings
        self._commanded = False                      # the host wrote since the last tick

    # ------------------------------------------------------------------ state
    def outputs(self) -> dict[int, int]:
        out = {}
        for pin in sorted(self.modes):
            if self.modes[pin] == fm.MODE_OUTPUT:
                out[pin] = self.levels.get(pin, 0)
            elif self.modes[pin] == fm.MODE_PWM:
                out[pin] = int(self.duties.get(pin, 0) > 0)
        return out

    def vent(self) -> None:
        for pin in self.levels:
            self.levels[pin] = 0
        for pin in self.duties:
            self.duties[pin] = 0

    def pressures_kpa(self) -> dict[int, float]:
        return self.plant.pressures_kpa() if self.plant is not None else {}

    def full_scale_kpa(self) -> float:
        """A PWM pin's set-point at duty 255, kPa: the plant's supply."""
        supply = getattr(self.plant, "supply_mpa", None)
        return 1000.0 * supply if supply else _ON_KPA

    def setpoints_kpa(self) -> dict[int, float]:
        """The set-point of every driven pin, kPa (0: vented), as the plant takes them."""
        out = {}
        for pin, mode in self.modes.items():
            if mode == fm.MODE_OUTPUT:
                out[pin] = self.full_scale_kpa() if self.levels.get(pin, 0) else 0.0
            elif mode == fm.MODE_PWM:
                out[pin] = self.duties.get(pin, 0) / fm.PWM_MAX * self.full_scale_kpa()
        return out

    def clock_us(self, now: float) -> int:
        """The board's ``micros()`` at host monotonic ``now`` (it wraps at 2**32)."""
        return int((now - self.created) * 1e6) % (1 << 32)

    def modarm_inputs(self) -> tuple[str, ...]:
        """The inputs it lists in answer to modarm's sysex (a plant's non-analog ones)."""
        if self.plant is None:
            return ()
        return tuple(i for i in self.plant.inputs() if not i.startswith("A"))

    # --------------------------------------------------------------- messages
    def receive(self, data: bytes, now: float) -> Iterator[DeviceEvent]:
        for msg in self._parser.feed(data):
            replies: list[bytes] = []
            driven = False
            if isinstance(msg, fm.VersionQuery):
                name, args = "VERSION_QUERY", ()
                self.start_session(now)          # the host's handshake
                replies.append(fm.encode_version_report(*FIRMATA_VERSION))
            elif isinstance(msg, fm.FirmwareQuery):
                name, args = "FIRMWARE_QUERY", ()
                replies.append(fm.encode_firmware_report(*FIRMATA_VERSION, FIRMATA_FIRMWARE))
            elif isinstance(msg, fm.CapabilityQuery):
                name, args = "CAPABILITY_QUERY", ()
                replies.append(fm.encode_capability_response(self._capabilities()))
            elif isinstance(msg, fm.AnalogMappingQuery):
                name, args = "ANALOG_MAPPING_QUERY", ()
                by_pin = {pin: ch for ch, pin in self.analog_pins.items()}
                replies.append(fm.encode_analog_mapping_response(
                    [by_pin.get(p) for p in range(self.channels)]))
            elif isinstance(msg, fm.SetPinMode):
                name, args = "SET_PIN_MODE", (msg.pin, msg.mode)
                if msg.pin < self.channels and (msg.mode != fm.MODE_PWM or msg.pin in self.pwm_pins):
                    self.modes[msg.pin] = msg.mode
                    if msg.mode == fm.MODE_OUTPUT:
                        self.levels[msg.pin] = 0  # StandardFirmata writes LOW first
                    elif msg.mode == fm.MODE_PWM:
                        self.duties[msg.pin] = 0  # ... and analogWrite(pin, 0)
                    driven = True
            elif isinstance(msg, fm.DigitalPortMessage):
                name, args = "DIGITAL_PORT", (msg.port, msg.mask)
                for bit in range(8):  # only OUTPUT pins follow the port byte
                    pin = 8 * msg.port + bit
                    if self.modes.get(pin) == fm.MODE_OUTPUT:
                        self.levels[pin] = (msg.mask >> bit) & 1
                driven = True
            elif isinstance(msg, fm.SetDigitalPinValue):
                name, args = "SET_DIGITAL_PIN", (msg.pin, msg.value)
                if self.modes.get(msg.pin) == fm.MODE_OUTPUT:
                    self.levels[msg.pin] = msg.value & 1
                driven = True
            elif isinstance(msg, (fm.AnalogMessage, fm.ExtendedAnalog)):
                name = "ANALOG_MESSAGE" if isinstance(msg, fm.AnalogMessage) else "EXTENDED_ANALOG"
                args = (msg.pin, msg.value)
                if self.modes.get(msg.pin) == fm.MODE_PWM:   # analogWrite: above 255 is HIGH
                    self.duties[msg.pin] = min(msg.value, fm.PWM_MAX)
                driven = True
            elif isinstance(msg, fm.ReportAnalog):
                name, args = "REPORT_ANALOG", (msg.channel, msg.enable)
                if msg.channel in self.analog_pins:
                    if msg.enable:
                        self.reporting.add(msg.channel)
                    else:
                        self.reporting.discard(msg.channel)
            elif isinstance(msg, fm.SamplingInterval):
                name, args = "SAMPLING_INTERVAL", (msg.ms,)
                self.sampling_s = max(msg.ms, MIN_SAMPLING_MS) / 1000
            elif isinstance(msg, fm.ModarmSysex) and self.plant is not None:
                if msg.kind == fm.MODARM_QUERY:
                    name, args = "SYSEX_0D_QUERY", ()
                    replies.append(fm.encode_modarm(fm.MODARM_INPUTS,
                                                    ",".join(self.modarm_inputs())))
                elif msg.kind == fm.MODARM_GET:
                    wanted = tuple(t for t in msg.text.split(",") if t)
                    name, args = "SYSEX_0D_GET", wanted
                    replies += self._get(wanted, now)
                else:
                    name, args = "SYSEX_0D_" + msg.kind.decode(), (msg.text,)
            else:   # StandardFirmata ignores a sysex it does not know (modarm's too)
                name, args = type(msg).__name__.upper(), ()
            if driven and self.plant is not None:
                self.plant.command(now, self.setpoints_kpa())
                self._commanded = True
            yield DeviceEvent(name, args, fm.encode(msg), replies)

    def _capabilities(self) -> list:
        by_pin = {pin: ch for ch, pin in self.analog_pins.items()}
        pins = []
        for pin in range(self.channels):
            modes = [(fm.MODE_INPUT, 1), (fm.MODE_OUTPUT, 1)]
            if pin in by_pin:
                modes.append((fm.MODE_ANALOG, 10))
            if pin in self.pwm_pins:
                modes.append((fm.MODE_PWM, 8))
            pins.append(tuple(modes))
        return pins

    # ------------------------------------------------------------------ time
    def tick(self, now: float) -> str | None:
        """Step the plant; queue the reports that are due (:meth:`pushed`).  No
        watchdog: a silent host leaves the pins as they are."""
        reporting = bool(self.reporting) or self._asked
        if self.plant is None:
            if not self.reporting:
                self._next_sample = None
                return None
            if self._next_sample is None or now >= self._next_sample:
                self._next_sample = now + self.sampling_s
                # nothing on the pins: they read 0
                self._pushed += [fm.encode_analog_message(ch, 0) for ch in sorted(self.reporting)]
            return None
        if self.epoch is None:
            return None
        setpoints = self.setpoints_kpa()
        # The arm rests until the host first energises a valve: no ticks before, so the
        # board is idle when that command comes and the plant's clock starts on time.
        self._moved = self._moved or any(sp > 0 for sp in setpoints.values())
        if not self._moved:
            return None
        # A tick's state depends on the valve commands until it: once the host's command
        # (at its last tick) has come, compute the plant's next tick at once, whatever the
        # phase of the host's ticks to the plant's; without one, a little before the half
        # tick the plant's own ask would wait for.
        period = 1.0 / getattr(self.plant, "tick_hz", 100.0)
        at = now + _LEAD_TICKS * period
        if self._commanded:
            latest = self.plant.latest(now)
            if latest:      # the next tick's time: a tick after the newest computed
                due = max(t for t, _ in latest.values()) + period
                if due - now <= 1.5 * period:
                    at = max(at, due - 0.5 * period + 1e-6)
        self._commanded = False
        self.plant.step(at if reporting else now, setpoints, asked=reporting)
        if reporting:
            self._report(now)
        return None

    def _report(self, now: float) -> None:
        latest = self.plant.latest(now)
        if not latest:
            return
        newest = max(t for t, _ in latest.values())
        if self._sampled is not None and newest < self._sampled + self.sampling_s - 1e-6:
            return
        self._sampled = newest
        for ch in sorted(self.reporting):
            name = f"A{ch}"
            reading = latest.get(name)
            if reading is None or reading[0] == self._reported.get(name):
                continue
            counts = reading[1][0]
            if counts != counts:          # not a number: the ADC has nothing to send
                continue
            self._reported[name] = reading[0]
            self._pushed.append(fm.encode_analog_message(ch, int(min(max(round(counts), 0),
                                                                     fm.MAX_14BIT))))

    def _get(self, wanted: tuple[str, ...], now: float) -> list[bytes]:
        """The answer to ``G``: the newest reading of each input asked that the board has
        (a silent sensor's reading ages), stamped with the board's clock now."""
        self._asked = True
        if self.epoch is None:
            return []
        if self._moved:     # the tick that is due first (the arm rests before)
            self.plant.step(now, self.setpoints_kpa(), asked=True)
        latest = self.plant.latest(now)
        t_us = self.clock_us(now)
        out = []
        have = self.modarm_inputs()
        for name in wanted:
            reading = latest.get(name) if name in have else None
            if reading is not None:
                age_us = max(0, int(round((now - reading[0]) * 1e6)))
                out.append(fm.encode_modarm(fm.MODARM_READING,
                                            fm.reading_text(t_us, name, age_us, reading[1])))
        return out

    def pushed(self) -> list[bytes]:
        out, self._pushed = self._pushed, []
        return out

    def start_session(self, now: float) -> None:
        # (``modarm emulate`` freezes the plant's objects out of the collector's full
        # passes before it serves: they would stall the board mid-run)
        super().start_session(now)
        self._sampled, self._reported, self._moved, self._asked = None, {}, False, False


__all__ = ["FirmataBoard", "FIRMATA_VERSION", "FIRMATA_FIRMWARE"]
